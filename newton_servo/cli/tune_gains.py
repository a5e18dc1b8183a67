"""`scripts/tune_gains.py`: tune the classical controllers' gains on the tuning task (hard static targets, initial
roll and pitch in +-0.3 rad and body rates in +-1 rad/s; `newton_servo.control.tuning`).

    tune_gains.py --controller classical3d --method cem [--generations 16] [--start naive] [--out configs/classical_gains.json]

The result (gains, how and on which task they were found, what they score on the standard protocol and on
held-out tuning episodes) is merged into the gains file, which every later evaluation reads and none changes;
the evaluations use the tuning with the best standard-protocol reward.
"""

from __future__ import annotations

import time

from newton_servo.cli import ArgumentParser, positive_int, run_main
from newton_servo.config import EnvConfig
from newton_servo.control.agents import DEFAULT_GAINS
from newton_servo.control.controllers import CONTROLLERS, ServoGains
from newton_servo.devices import resolve_device


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="tune_gains.py", description="Tune Classical Servo 2D / 3D gains (the tuning task: hard "
                       "static targets, tilted and rotating initial states).")
    p.add_argument("--controller", choices=[*CONTROLLERS, "both"], default="both")
    p.add_argument("--method", choices=["cem", "gradient"], default="cem")
    p.add_argument("--generations", type=positive_int, default=16, help="CEM generations")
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
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    from newton_servo.control.diff_tuning import GradConfig, naive_gains  # noqa: PLC0415 (defers newton)
    from newton_servo.control.tuning import CEMConfig  # noqa: PLC0415 (defers newton)
    from newton_servo.evaluation.gains import (  # noqa: PLC0415 (defers newton)
        evaluate_gains,
        gains_entry,
        heldout_scores,
        record_gains,
        tune,
    )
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
        held = heldout_scores(kind, start, res["gains"], env_cfg, args.eval_episodes)
        print(f"[newton-servo] held-out tuning episodes ({held['episodes']}): reward {held['start']:.2f} at the start, "
              f"{held['tuned']:.2f} tuned", flush=True)
        entry = gains_entry(res, args.method, how, device, ev,
                            f"{args.eval_runs} runs x {args.eval_episodes} episodes, hard static, from evaluation seed 0",
                            time.time() - t0, heldout=held, start=args.start)
        chosen = record_gains(args.out, kind, entry)
        print(f"[newton-servo] wrote {args.out} ({kind}; evaluations use its {chosen} tuning)", flush=True)
    return 0


def entry() -> int:
    return run_main(main)
