"""`scripts/reproduce.py`: the whole study of SPEC 7, resumable, into --out (default results/)."""

from __future__ import annotations

from newton_servo.cli import (
    GPU_JOBS, ArgumentParser, add_part_arguments, add_ray_arguments, positive_int, print_left, ray_config, run_main,
    run_overrides, study_device,
)
from newton_servo.config import default_num_envs
from newton_servo.study.jobs import StudyConfig

CPU_BUDGET = 4_000_000
"""Env-steps per training run on a CPU: the committed study (35 runs in 68 min on 2 cores)."""
GPU_BUDGET = 40_000_000
"""Env-steps per training run on a GPU: the GPU main job's budget (about 21 s of training on an H100)."""


def main(argv: list[str]) -> int:
    d = StudyConfig()
    p = ArgumentParser(prog="reproduce.py", description="Run the paper's study: trainings, evaluations, tables, "
                                                        "figure and REPORT.md. A finished part is found and skipped.")
    p.add_argument("--budget", type=positive_int, default=None,
                   help=f"env-steps per training run (default {CPU_BUDGET:,} on CPU, {GPU_BUDGET:,} on GPU)")
    p.add_argument("--gpus", type=positive_int, default=1, help="spread the training runs over this many GPUs")
    add_part_arguments(p, d, "the tables, figure and REPORT.md of the finished study", "--budget and --num-envs")
    add_ray_arguments(p)
    args = p.parse_args(argv)
    from newton_servo.study.run import report_only, run_study, saved_study  # noqa: PLC0415 (defers newton, rsl-rl)

    if args.report_only:
        saved = saved_study(args.out)
        cfg = StudyConfig(out=args.out, seeds=args.seeds or saved.seeds, budget_env_steps=args.budget or
                          saved.budget_env_steps, num_envs=args.num_envs or saved.num_envs,
                          episodes=args.episodes or saved.episodes)
        return _print_result(report_only(cfg), cfg)
    device = study_device(args)
    gpu = device.startswith("cuda")
    cfg = StudyConfig(out=args.out, seeds=args.seeds or d.seeds, device=device,
                      budget_env_steps=args.budget or (GPU_BUDGET if gpu else CPU_BUDGET),
                      num_envs=args.num_envs or default_num_envs(device), episodes=args.episodes or d.episodes,
                      jobs=args.jobs or (GPU_JOBS * args.gpus if gpu else 1), gpus=args.gpus,
                      stop_after_s=None if args.stop_after is None else 60.0 * args.stop_after,
                      overrides=run_overrides(args.config), ray=ray_config(args))
    result = run_study(cfg)
    return print_left(result.left, args.stop_after) if result.left.any else _print_result(result, cfg)


def _print_result(result, cfg) -> int:
    print(f"[newton-servo] wrote {len(result.tables)} tables, training_curves.png and REPORT.md to {cfg.out}")
    for claim, verdict, evidence in result.claims:
        print(f"  {verdict:>14}: {claim} -- {evidence}")
    return 0


def entry() -> int:
    return run_main(main)
