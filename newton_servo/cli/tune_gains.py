"""`scripts/tune_gains.py`: tune the classical controllers' gains under nominal static targets.

    tune_gains.py --controller classical3d --method cem [--generations 10] [--out configs/classical_gains.json]

The result (gains, how they were found, what they score on the standard protocol) is merged into the
gains file, which every later evaluation reads and none changes.
"""

from __future__ import annotations

import time

from newton_servo.cli import ArgumentParser, positive_int, run_main
from newton_servo.config import EnvConfig
from newton_servo.control.agents import DEFAULT_GAINS
from newton_servo.control.controllers import CONTROLLERS, ServoGains
from newton_servo.devices import resolve_device


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="tune_gains.py", description="Tune Classical Servo 2D / 3D gains (nominal static targets).")
    p.add_argument("--controller", choices=[*CONTROLLERS, "both"], default="both")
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
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    from newton_servo.control.diff_tuning import GradConfig, naive_gains  # noqa: PLC0415 (defers newton)
    from newton_servo.control.tuning import CEMConfig  # noqa: PLC0415 (defers newton)
    from newton_servo.evaluation.gains import evaluate_gains, gains_entry, record_gains, tune  # noqa: PLC0415 (newton)
    from newton_servo.evaluation.tables import format_table  # noqa: PLC0415 (defers newton, through the protocol)

    device = resolve_device(args.device)
    env_cfg = EnvConfig(device=device)
    start = naive_gains() if args.start == "naive" else ServoGains()
    cem = CEMConfig(population=args.population, elites=max(2, args.population // 4), generations=args.generations,
                    episodes_per_candidate=args.episodes, seed=args.seed)
    grad = GradConfig(steps=args.steps, horizon=args.horizon, seed=args.seed)
    for kind in list(CONTROLLERS) if args.controller == "both" else [args.controller]:
        print(f"[newton-servo] tuning {kind} by {args.method} from the {args.start} start on {device}", flush=True)
        res, how = tune(kind, args.method, env_cfg, start, args.start, cem, grad, progress=lambda s: print(s, flush=True))
        t0 = time.time()
        ev = evaluate_gains(kind, res["gains"], env_cfg, args.eval_episodes, args.eval_runs)
        print(format_table({f"{kind} ({args.method})": ev}), flush=True)
        entry = gains_entry(res, args.method, how, device, ev,
                            f"{args.eval_runs} runs x {args.eval_episodes} episodes, hard static", time.time() - t0)
        record_gains(args.out, kind, args.method, entry, args.make_default)
        print(f"[newton-servo] wrote {args.out} ({kind})", flush=True)
    return 0


def entry() -> int:
    return run_main(main)
