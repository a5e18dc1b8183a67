"""`scripts/realism_study.py`: the realism study (issue 26), resumable and in parts, into --out (default
results/realism/): Visual PPO trained ideal and with the crazyflie preset, the classical controllers with frozen and
retuned gains, each evaluated ideal, under the preset and along single-factor sweeps; tables, figures, REPORT.md.

    realism_study.py [--device cuda] [--seeds 5] [--budget 40000000] [--sweeps cue_latency=0,1,2,3,4 wind=0,1,2]
    realism_study.py --stop-after 50          # a part: exits 75 with work left; the same command continues
    realism_study.py --report-only            # re-render the outputs from the files
"""

from __future__ import annotations

import argparse
import dataclasses
import types

from newton_servo.cli import (
    EXIT_PARTIAL,
    GPU_JOBS,
    ArgumentParser,
    add_part_arguments,
    add_ray_arguments,
    existing_file,
    positive_int,
    ray_config,
    run_main,
    run_overrides,
)
from newton_servo.config import default_num_envs
from newton_servo.devices import resolve_device
from newton_servo.study.realism import (
    CPU_BUDGET_ENV_STEPS,
    CPU_SEEDS,
    DEFAULT_SWEEPS,
    FACTORS,
    GPU_BUDGET_ENV_STEPS,
    GPU_SEEDS,
    RealismConfig,
)


def sweep(text: str) -> tuple[str, tuple[float, ...]]:
    """'cue_latency=0,1,2' -> ('cue_latency', (0.0, 1.0, 2.0))."""
    name, sep, values = text.partition("=")
    if not sep or name not in FACTORS:
        raise argparse.ArgumentTypeError(f"expected FACTOR=V,V,... with a factor of {', '.join(FACTORS)}, got '{text}'")
    try:
        return name, tuple(float(v) for v in values.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers after {name}=, got '{values}'") from None


def build_parser() -> ArgumentParser:
    d = RealismConfig()
    p = ArgumentParser(prog="realism_study.py", description="Which flight-realism factor breaks the ideal-trained "
                       "policy first, and does training with the crazyflie preset buy it back? Resumable.")
    p.add_argument("--budget", type=positive_int, default=None, help=f"env-steps per training run (default "
                   f"{CPU_BUDGET_ENV_STEPS:,} on CPU, {GPU_BUDGET_ENV_STEPS:,} on GPU)")
    p.add_argument("--gpus", type=positive_int, default=1, help="spread the training runs over this many GPUs")
    p.add_argument("--sweeps", type=sweep, nargs="+", default=None, metavar="FACTOR=V,V",
                   help="the single-factor sweeps to run, each with its values (default: "
                        + " ".join(f"{k}={','.join(f'{v:g}' for v in vals)}" for k, vals in DEFAULT_SWEEPS) + ")")
    p.add_argument("--no-sweeps", action="store_true", help="only the ideal and crazyflie conditions")
    p.add_argument("--gains", type=existing_file, default=d.gains, help="the frozen gains file (the retuning's start)")
    p.add_argument("--tune-population", type=positive_int, default=d.tune_population)
    p.add_argument("--tune-generations", type=positive_int, default=d.tune_generations)
    p.add_argument("--tune-episodes", type=positive_int, default=d.tune_episodes, help="episodes per CEM candidate")
    shown = types.SimpleNamespace(seeds=f"{CPU_SEEDS} on CPU, {GPU_SEEDS} on GPU", episodes=d.episodes, out=d.out)
    add_part_arguments(p, shown, "the tables, figures and REPORT.md of the finished study",
                       "--seeds, --budget, --num-envs, --episodes and --sweeps")
    add_ray_arguments(p)  # the retuning runs in this process, on --device: a GPU study's driver needs one too
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    from newton_servo.study.realism_run import report_only, run_realism, saved_realism  # noqa: PLC0415 (defers newton)

    sweeps = () if args.no_sweeps else tuple(args.sweeps) if args.sweeps else None
    if args.report_only:
        saved = saved_realism(args.out)
        cfg = dataclasses.replace(saved, seeds=args.seeds or saved.seeds, episodes=args.episodes or saved.episodes,
                                  budget_env_steps=args.budget or saved.budget_env_steps,
                                  num_envs=args.num_envs or saved.num_envs,
                                  sweeps=saved.sweeps if sweeps is None else sweeps)
        return _print_result(report_only(cfg), cfg)
    device = resolve_device(args.device)
    gpu = device.startswith("cuda")
    cfg = RealismConfig(out=args.out, seeds=args.seeds or (GPU_SEEDS if gpu else CPU_SEEDS),
                        budget_env_steps=args.budget or (GPU_BUDGET_ENV_STEPS if gpu else CPU_BUDGET_ENV_STEPS),
                        num_envs=args.num_envs or default_num_envs(device), device=device,
                        episodes=args.episodes or RealismConfig().episodes,
                        jobs=args.jobs or (GPU_JOBS * args.gpus if gpu else 1), gpus=args.gpus,
                        stop_after_s=None if args.stop_after is None else 60.0 * args.stop_after,
                        overrides=run_overrides(args.config), sweeps=DEFAULT_SWEEPS if sweeps is None else sweeps,
                        gains=args.gains, tune_population=args.tune_population,
                        tune_generations=args.tune_generations, tune_episodes=args.tune_episodes,
                        ray=ray_config(args))
    result = run_realism(cfg)
    if result.any:
        left = result.left
        why = f"after {args.stop_after:g} min" if left.why == "time" else "on a signal"
        print(f"[newton-servo] stopped {why}: {left.train} training runs, {result.tunings_left} tunings and "
              f"{left.eval} evaluations left; run the same command again to continue")
        return EXIT_PARTIAL
    return _print_result(result, cfg)


def _print_result(result, cfg) -> int:
    print(f"[newton-servo] wrote realism.md, realism.csv, {len(cfg.sweeps)} sweep figures and REPORT.md to {cfg.out}")
    for line in result.answers:
        print(f"  {line}")
    return 0


def entry() -> int:
    return run_main(main)
