"""`scripts/tune_gains.py`: tune the classical controllers' gains under nominal static targets.

    tune_gains.py --controller classical3d --method cem [--generations 10] [--out configs/classical_gains.json]

The result (gains, how they were found, what they score on the standard protocol) is merged into the
gains file, which every later evaluation reads and none changes.
"""

from __future__ import annotations

import json
import pathlib
import time

from newton_servo.cli import ArgumentParser, positive_int, run_main
from newton_servo.runio import atomic_write_json


def main(argv: list[str]) -> int:
    from newton_servo.agents import DEFAULT_GAINS  # noqa: PLC0415

    p = ArgumentParser(prog="tune_gains.py", description="Tune Classical Servo 2D / 3D gains (nominal static targets).")
    p.add_argument("--controller", choices=["classical2d", "classical3d", "both"], default="both")
    p.add_argument("--method", choices=["cem", "gradient"], default="cem")
    p.add_argument("--generations", type=positive_int, default=10, help="CEM generations")
    p.add_argument("--steps", type=positive_int, default=100, help="Adam steps (gradient method)")
    p.add_argument("--horizon", type=positive_int, default=150, help="policy steps per gradient window")
    p.add_argument("--start", choices=["hand", "naive"], default="hand",
                   help="start from the hand-set gains or the naive start (every gain 0.1)")
    p.add_argument("--population", type=positive_int, default=24)
    p.add_argument("--episodes", type=positive_int, default=48, help="episodes per candidate and generation")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="auto")
    p.add_argument("--out", default=str(DEFAULT_GAINS), help="gains file to update (default configs/classical_gains.json)")
    p.add_argument("--eval-episodes", type=positive_int, default=200)
    p.add_argument("--eval-runs", type=positive_int, default=5)
    p.add_argument("--make-default", action="store_true",
                   help="make these the gains evaluations use (CEM results always are)")
    args = p.parse_args(argv)
    from newton_servo.agents import make_classical  # noqa: PLC0415
    from newton_servo.config import EnvConfig  # noqa: PLC0415
    from newton_servo.controllers import ServoGains  # noqa: PLC0415
    from newton_servo.evaluate import EvalConfig, evaluate_agent, format_table  # noqa: PLC0415
    from newton_servo.train import resolve_device  # noqa: PLC0415

    device = resolve_device(args.device)
    env_cfg = EnvConfig(device=device)
    out = pathlib.Path(args.out)
    data = json.loads(out.read_text()) if out.is_file() else {}
    kinds = ["classical2d", "classical3d"] if args.controller == "both" else [args.controller]
    from newton_servo.diff_tuning import naive_gains  # noqa: PLC0415

    start = naive_gains() if args.start == "naive" else ServoGains()
    for kind in kinds:
        print(f"[newton-servo] tuning {kind} by {args.method} from the {args.start} start on {device}", flush=True)
        if args.method == "cem":
            from newton_servo.tuning import CEMConfig, cem_tune  # noqa: PLC0415

            cfg = CEMConfig(population=args.population, elites=max(2, args.population // 4),
                            generations=args.generations, episodes_per_candidate=args.episodes, seed=args.seed)
            res = cem_tune(kind, env_cfg, cfg, start=start, progress=lambda s: print(s, flush=True))
            how = (f"cross-entropy method over log-gains from the {args.start} start: population {cfg.population}, "
                   f"{cfg.elites} elites, {cfg.generations} generations, {cfg.episodes_per_candidate} episodes per "
                   f"candidate (common random numbers), objective = mean episode reward, hard static, seed {cfg.seed}")
        else:
            from newton_servo.diff_tuning import GradConfig, gradient_tune  # noqa: PLC0415

            cfg = GradConfig(steps=args.steps, horizon=args.horizon, seed=args.seed)
            res = gradient_tune(kind, env_cfg, cfg, start=start, progress=lambda s: print(s, flush=True))
            how = res["how"]
        gains = res["gains"]
        t0 = time.time()
        ev = evaluate_agent(lambda env: make_classical(kind, env, gains), env_cfg,
                            EvalConfig(episodes=args.eval_episodes, runs=args.eval_runs), label=kind)
        print(format_table({f"{kind} ({args.method})": ev}), flush=True)
        entry = {
            "gains": {k: v for k, v in gains.__dict__.items()},
            "method": args.method,
            "how": how,
            "tuning_wall_s": res["wall_s"],
            "device": device,
            "search_score": res.get("search_score"),
            "evaluation": {k: {"mean": v["mean"], "std": v["std"]} for k, v in ev["metrics"].items()
                           if not k.startswith("term/")},
            "evaluation_protocol": f"{args.eval_runs} runs x {args.eval_episodes} episodes, hard static",
            "evaluation_wall_s": time.time() - t0,
            "history": res["history"],
            "date": time.strftime("%Y-%m-%d"),
        }
        if args.method == "cem" or args.make_default or kind not in data:
            data[kind] = entry
        data.setdefault("by_method", {}).setdefault(kind, {})[args.method] = entry
        atomic_write_json(out, data)
        print(f"[newton-servo] wrote {out} ({kind})", flush=True)
    return 0


def entry() -> int:
    return run_main(main)
