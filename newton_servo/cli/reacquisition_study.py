"""`scripts/reacquisition_study.py`: the re-acquisition study (issue 27), resumable, into --out (default
results/reacquisition/): Visual PPO 12-D, with the memory observation, a GRU and a CNN on the mask, against both
classical controllers with search, under occlusions, jumps, evasive motion, a same-colour decoy and clutter.

    reacquisition_study.py [--seeds 3] [--budget 4000000] [--cnn-budget 250000] [--cnn-num-envs 256] [--jobs 2]
    reacquisition_study.py --stop-after 600     # a part: exits 75 with work left; the same command continues
    reacquisition_study.py --report-only        # re-render the outputs from the files
"""

from __future__ import annotations

import dataclasses

from newton_servo.cli import (
    EXIT_PARTIAL,
    ArgumentParser,
    add_ray_arguments,
    positive_float,
    positive_int,
    ray_config,
    run_main,
    study_device,
)
from newton_servo.study.reacquisition import ReacquisitionConfig


def build_parser() -> ArgumentParser:
    d = ReacquisitionConfig()
    p = ArgumentParser(prog="reacquisition_study.py", description="Target loss and re-acquisition: memory, "
                       "recurrent and pixel policies against classical controllers with search. Resumable.")
    p.add_argument("--out", default=d.out)
    p.add_argument("--seeds", type=positive_int, default=d.seeds)
    p.add_argument("--budget", type=positive_int, default=d.budget_env_steps, help="env-steps per training run")
    p.add_argument("--cnn-budget", type=positive_int, default=d.cnn_budget_env_steps,
                   help="env-steps of the CNN's runs and of its 12-D reference")
    p.add_argument("--num-envs", type=positive_int, default=d.num_envs)
    p.add_argument("--cnn-num-envs", type=positive_int, default=d.cnn_num_envs,
                   help="environments of the CNN's runs and of its 12-D reference")
    p.add_argument("--episodes", type=positive_int, default=d.episodes, help="episodes per evaluation")
    p.add_argument("--jobs", type=positive_int, default=d.jobs, help="training runs at once")
    p.add_argument("--device", default="cpu")
    p.add_argument("--stop-after", type=positive_float, help="start no new work after this many seconds")
    p.add_argument("--report-only", action="store_true", help="re-render the outputs from the study's files")
    add_ray_arguments(p)
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    from newton_servo.study.reacquisition import run_study, saved_config  # noqa: PLC0415 (defers newton)
    from newton_servo.study.reacquisition_report import write_outputs  # noqa: PLC0415 (defers matplotlib)

    if args.report_only:
        for path in write_outputs(saved_config(args.out)):
            print(f"[newton-servo] wrote {path}")
        return 0
    cfg = ReacquisitionConfig(out=args.out, seeds=args.seeds, budget_env_steps=args.budget,
                              cnn_budget_env_steps=args.cnn_budget, num_envs=args.num_envs,
                              cnn_num_envs=args.cnn_num_envs,
                              device=study_device(args), episodes=args.episodes, jobs=args.jobs,
                              stop_after_s=args.stop_after, ray=ray_config(args))
    left = run_study(dataclasses.replace(cfg), quiet=False)
    if left:
        print(f"[newton-servo] {left} jobs left; run the same command again to continue")
        return EXIT_PARTIAL
    print(f"[newton-servo] the study is done: {cfg.out}/REPORT.md")
    return 0


def entry() -> int:
    return run_main(main)
