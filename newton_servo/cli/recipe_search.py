"""`scripts/recipe_search.py`: choose a training recipe on search seeds from a stated grid, then validate it on
held-out seeds (with the baseline recipe on the same seeds); resumable and in parts, into --out (default
results/recipe/)."""

from __future__ import annotations

from newton_servo.cli import (
    EXIT_PARTIAL, GPU_JOBS, ArgumentParser, non_negative_int, positive_float, positive_int, print_left, run_main,
)
from newton_servo.config import default_num_envs
from newton_servo.devices import resolve_device
from newton_servo.study.jobs import CANDIDATES, RecipeConfig

CPU_BUDGET = 12_000_000
"""The CPU main job's env-steps."""
GPU_BUDGET = 40_000_000
"""The GPU main job's env-steps."""


def main(argv: list[str]) -> int:
    d = RecipeConfig()
    p = ArgumentParser(prog="recipe_search.py", description=__doc__.splitlines()[0].split(": ", 1)[1])
    p.add_argument("--candidates", nargs="+", choices=list(CANDIDATES), default=list(d.candidates))
    p.add_argument("--search-seeds", type=non_negative_int, nargs="+", default=list(d.search_seeds))
    p.add_argument("--heldout-seeds", type=non_negative_int, nargs="+", default=list(d.heldout_seeds))
    p.add_argument("--recipe", choices=list(CANDIDATES), help="skip the search: validate this recipe")
    p.add_argument("--search-only", action="store_true", help="stop after the search (writes search.json)")
    p.add_argument("--no-baseline", action="store_true", help="validate the recipe alone (no baseline beside it)")
    p.add_argument("--curriculum", default=d.curriculum)
    p.add_argument("--budget", type=positive_int, help=f"env-steps per run (default {CPU_BUDGET:,} CPU, {GPU_BUDGET:,} GPU)")
    p.add_argument("--num-envs", type=positive_int, help="training environments (default 1024 CPU, 4096 GPU)")
    p.add_argument("--episodes", type=positive_int, default=d.episodes)
    p.add_argument("--runs", type=positive_int, default=d.runs, help="evaluation runs per seed")
    p.add_argument("--device", default="auto")
    p.add_argument("--jobs", type=positive_int, help=f"training runs at once (default 1 CPU, {GPU_JOBS} GPU)")
    p.add_argument("--out", default=d.out)
    p.add_argument("--stop-after", type=positive_float, metavar="MIN",
                   help=f"start no new run or evaluation after MIN minutes; exit {EXIT_PARTIAL}; the same command continues")
    args = p.parse_args(argv)
    from newton_servo.study.recipe import run_recipe  # noqa: PLC0415 (defers newton and rsl-rl)

    device = resolve_device(args.device)
    gpu = device.startswith("cuda")
    cfg = RecipeConfig(out=args.out, candidates=tuple(args.candidates), search_seeds=tuple(args.search_seeds),
                       heldout_seeds=tuple(args.heldout_seeds), curriculum=args.curriculum,
                       budget_env_steps=args.budget or (GPU_BUDGET if gpu else CPU_BUDGET),
                       num_envs=args.num_envs or default_num_envs(device), device=device, episodes=args.episodes,
                       runs=args.runs, jobs=args.jobs or (GPU_JOBS if gpu else 1),
                       stop_after_s=None if args.stop_after is None else 60.0 * args.stop_after, recipe=args.recipe,
                       search_only=args.search_only, baseline=not args.no_baseline)
    result = run_recipe(cfg)
    if result.left.any:
        return print_left(result.left, args.stop_after)
    if cfg.search_only:
        print(f"[newton-servo] searched {', '.join(cfg.candidates)}: the best is {result.recipe}; wrote search.json to "
              f"{cfg.out}")
        return 0
    print(f"[newton-servo] recipe {result.recipe}: {result.heldout_met} of {result.heldout_seeds} held-out seeds meet "
          f"the targets; wrote recipe.md, search.csv, heldout.csv and recipe.json to {cfg.out}")
    return 0


def entry() -> int:
    return run_main(main)
