"""`scripts/diffsim_study.py`: APG, SHAC and PPO over seeds on the hard static task, each run's checkpoints evaluated
along the way, into --out (default results/diffsim/): curves against wall-clock and env-steps, a summary per method
and REPORT.md (issue 29). Resumable: the same command again keeps the finished runs and evaluations."""

from __future__ import annotations

from newton_servo.cli import ArgumentParser, non_negative_int, parse_overrides, positive_int, run_main
from newton_servo.config.presets import PRESETS
from newton_servo.devices import resolve_device


def main(argv: list[str]) -> int:
    from newton_servo.study.diffsim import METHODS, DiffsimConfig  # noqa: PLC0415 (light: no newton, no torch)

    d = DiffsimConfig()
    p = ArgumentParser(prog="diffsim_study.py", description=__doc__.splitlines()[0])
    p.add_argument("--methods", nargs="+", choices=METHODS, default=list(d.methods))
    p.add_argument("--seeds", type=non_negative_int, nargs="+", default=list(d.seeds))
    p.add_argument("--realism", choices=list(PRESETS), default=d.realism,
                   help="train and evaluate every run under this preset (default ideal)")
    p.add_argument("--iterations", type=positive_int, default=d.diff_iterations,
                   help=f"windows of an APG or SHAC run (default {d.diff_iterations})")
    p.add_argument("--num-envs", type=positive_int, default=d.diff_num_envs,
                   help=f"environments of an APG or SHAC run (default {d.diff_num_envs})")
    p.add_argument("--ppo-budget", type=positive_int, default=d.ppo_budget,
                   help=f"env-steps of a PPO run (default {d.ppo_budget:,})")
    p.add_argument("--checkpoints", type=positive_int, default=d.checkpoints,
                   help=f"checkpoints evaluated along each run (default {d.checkpoints})")
    p.add_argument("--episodes", type=positive_int, default=d.episodes, help="episodes per evaluation")
    p.add_argument("--device", default="auto")
    p.add_argument("--out", default=str(d.out))
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a config field of every APG and SHAC run, e.g. apg.learning_rate=1e-3")
    p.add_argument("--report-only", action="store_true", help="rewrite REPORT.md from the summaries in --out")
    args = p.parse_args(argv)
    import pathlib  # noqa: PLC0415

    if args.report_only:
        from newton_servo.study.diffsim_report import write_report  # noqa: PLC0415

        write_report(pathlib.Path(args.out))
        return 0
    from newton_servo.study.diffsim import run_study  # noqa: PLC0415
    from newton_servo.study.diffsim_report import summary_table  # noqa: PLC0415

    cfg = DiffsimConfig(out=pathlib.Path(args.out), methods=tuple(args.methods), seeds=tuple(args.seeds),
                        realism=args.realism, device=resolve_device(args.device), diff_num_envs=args.num_envs,
                        diff_iterations=args.iterations, ppo_budget=args.ppo_budget, checkpoints=args.checkpoints,
                        episodes=args.episodes, overrides=parse_overrides(args.set, None))
    summary = run_study(cfg, log=lambda line: print(line, flush=True))
    print(summary_table(summary))
    return 0


def entry() -> int:
    return run_main(main)
