"""`scripts/budget_sweep.py`: Direct PPO's static result against its training budget, and the smallest budget
that converges (SPEC 5), resumable, into --out (default results/budget_sweep/)."""

from __future__ import annotations

import argparse

from newton_servo.cli import (
    GPU_JOBS,
    ArgumentParser,
    add_part_arguments,
    add_ray_arguments,
    print_left,
    ray_config,
    run_main,
    run_overrides,
    study_device,
)
from newton_servo.config import default_num_envs
from newton_servo.study.jobs import SweepConfig

CPU_BUDGETS = (1_000_000, 2_000_000, 4_000_000, 8_000_000)
"""Default budgets on a CPU [env-steps]: an estimated 37 min for 5 seeds on 2 cores (from the CPU study's 117 s per
4 M run; this sweep has not been run on a CPU)."""
GPU_BUDGETS = (5_000_000, 10_000_000, 20_000_000, 40_000_000, 80_000_000)
"""Default budgets on a GPU [env-steps], around the study's 40 M: 6.1 min of training for 5 seeds on an H100."""


def budget(text: str) -> int:
    """'5M', '2.5e6' or '5000000' env-steps, a positive whole number."""
    t = text.strip().lower().replace("_", "").replace(",", "")
    scale = 1_000_000 if t.endswith("m") else 1_000 if t.endswith("k") else 1
    try:
        value = float(t[:-1] if scale > 1 else t) * scale
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a budget in env-steps (5000000, 5e6 or 5M), got '{text}'") from None
    if not (value > 0 and value == value and value != float("inf")) or value != int(value):
        raise argparse.ArgumentTypeError(f"expected a positive whole number of env-steps, got '{text}'")
    return int(value)


def main(argv: list[str]) -> int:
    d = SweepConfig()
    p = ArgumentParser(prog="budget_sweep.py", description="Train Direct PPO at several budgets and seeds, evaluate "
                                                           "each policy on the hard static setting, and find the "
                                                           "smallest budget that converges. Resumable.")
    p.add_argument("--budgets", type=budget, nargs="+", default=None, metavar="B",
                   help="env-steps per run, e.g. 5M 10M 20M (default "
                        f"{' '.join(f'{b // 1_000_000}M' for b in CPU_BUDGETS)} on CPU, "
                        f"{' '.join(f'{b // 1_000_000}M' for b in GPU_BUDGETS)} on GPU)")
    add_part_arguments(p, d, "the table, figure and summary of the finished sweep", "--budgets and --num-envs")
    add_ray_arguments(p)
    args = p.parse_args(argv)
    from newton_servo.study.sweep import report_only, run_sweep, saved_sweep  # noqa: PLC0415 (defers newton, rsl-rl)

    if args.report_only:
        saved = saved_sweep(args.out)
        cfg = SweepConfig(out=args.out, budgets=tuple(args.budgets or saved.budgets), seeds=args.seeds or saved.seeds,
                          num_envs=args.num_envs or saved.num_envs, episodes=args.episodes or saved.episodes)
        return _print_result(report_only(cfg), cfg)
    device = study_device(args)
    gpu = device.startswith("cuda")
    cfg = SweepConfig(out=args.out, budgets=tuple(args.budgets or (GPU_BUDGETS if gpu else CPU_BUDGETS)),
                      seeds=args.seeds or d.seeds, num_envs=args.num_envs or default_num_envs(device), device=device,
                      episodes=args.episodes or d.episodes, jobs=args.jobs or (GPU_JOBS if gpu else 1),
                      stop_after_s=None if args.stop_after is None else 60.0 * args.stop_after,
                      overrides=run_overrides(args.config), ray=ray_config(args))
    result = run_sweep(cfg)
    return print_left(result.left, args.stop_after) if result.left.any else _print_result(result, cfg)


def _print_result(result, cfg) -> int:
    b = result.converged
    print(f"[newton-servo] wrote budget_sweep.md, .csv and .png to {cfg.out}; smallest converged budget: "
          + (f"{b:,} env-steps" if b is not None and b != max(cfg.budgets) else
             "not shown (only the largest passes)" if b is not None else "none"))
    return 0


def entry() -> int:
    return run_main(main)
