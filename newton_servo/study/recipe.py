"""A training recipe that reaches the target on every seed: a stated grid of candidate recipes, each trained on the
search seeds and scored on the fraction of them that meet the targets; the best one then trained on held-out seeds
the search never saw (beside the baseline recipe, on the same seeds), with a Clopper-Pearson interval on the share
of held-out seeds that meet the targets. Resumable and in parts, as the study is (`driver`).

    <out>/search/<candidate>/runs/<curriculum>-full-s<seed>/, evals/<run>__static.json
    <out>/heldout/<candidate>/runs/..., evals/...
    <out>/recipe.md, search.csv, heldout.csv, recipe.json, timing.json

The rule, stated in the output: a seed meets the targets when its hard static evaluation (`runs` x `episodes`)
has survival >= TARGET_SURVIVAL and success >= TARGET_SUCCESS; the recipe is the candidate with the largest fraction
of search seeds meeting them, ties broken by the mean static reward.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib

import numpy as np

from newton_servo.config import REPO_ROOT
from newton_servo.runio import atomic_write_json, atomic_write_text, read_curves, short_revision
from newton_servo.study.driver import Left, Part, drive
from newton_servo.study.jobs import BASELINE, CANDIDATES, EvalJob, Method, RecipeConfig, StudyConfig, eval_path, run_dir
from newton_servo.study.record import Timing, machines, parts_table, read_timing
from newton_servo.study.stats import md_table, ms, percent, table

TARGET_SURVIVAL = 0.97
TARGET_SUCCESS = 0.38
"""A seed's hard static survival and success must reach these (the paper's success level and 97 % survival)."""
TAIL_ITERATIONS = 50
"""The last iterations of a run whose training curves the diagnosis reads."""


@dataclasses.dataclass(frozen=True)
class RecipeResult:
    left: Left
    recipe: str | None = None
    heldout_met: int = 0
    heldout_seeds: int = 0


def _study(cfg: RecipeConfig, phase: str, candidate: str, seeds) -> StudyConfig:
    return StudyConfig(out=str(pathlib.Path(cfg.out) / phase / candidate), seeds=len(seeds),
                       budget_env_steps=cfg.budget_env_steps, num_envs=cfg.num_envs, device=cfg.device,
                       episodes=cfg.episodes, jobs=cfg.jobs, overrides=tuple(sorted(CANDIDATES[candidate].items())),
                       policy_runs=cfg.runs)


def _part(cfg: RecipeConfig, phase: str, candidate: str, seeds) -> Part:
    method = Method(cfg.curriculum)
    return Part(_study(cfg, phase, candidate, seeds), [method.run(s) for s in seeds],
                [EvalJob(method, "static", s) for s in seeds], label=f"{phase} {candidate}: ")


def search_parts(cfg: RecipeConfig) -> list[Part]:
    return [] if cfg.recipe else [_part(cfg, "search", c, cfg.search_seeds) for c in cfg.candidates]


def heldout_parts(cfg: RecipeConfig, recipe: str) -> list[Part]:
    """The chosen recipe on the held-out seeds, and (unless `cfg.baseline` is off) the baseline on the same seeds."""
    names = [recipe] + ([BASELINE] if recipe != BASELINE and cfg.baseline else [])
    return [_part(cfg, "heldout", c, cfg.heldout_seeds) for c in names]


def seed_results(part: Part) -> list[dict]:
    """Per seed of a part: its static metrics, whether it meets the targets, its training time and curve tail."""
    out = []
    for run, job in zip(part.runs, part.evals):
        metrics = json.loads(eval_path(part.cfg, job).read_text())["metrics"]
        m = {k: metrics[k]["mean"] for k in ("reward", "success", "survival", "center_error", "depth_error")}
        rows = read_curves(run_dir(part.cfg, run))
        tail = rows[-TAIL_ITERATIONS:]
        out.append({"seed": run.seed, **m, "meets": m["survival"] >= TARGET_SURVIVAL and m["success"] >= TARGET_SUCCESS,
                    "train_s": float(sum(r["collect_s"] + r["learn_s"] for r in rows)),
                    "tail_survival_mean": _mean(tail, "Metrics/survival"), "tail_survival_min": _min(tail, "Metrics/survival"),
                    "tail_success_mean": _mean(tail, "Metrics/success"),
                    "final_learning_rate": tail[-1].get("learning_rate", math.nan) if tail else math.nan,
                    "final_action_std": tail[-1].get("action_std", math.nan) if tail else math.nan})
    return out


def _mean(rows, key) -> float:
    x = np.array([r.get(key, math.nan) for r in rows], dtype=np.float64)
    return float(np.nanmean(x)) if np.isfinite(x).any() else math.nan


def _min(rows, key) -> float:
    x = np.array([r.get(key, math.nan) for r in rows], dtype=np.float64)
    return float(np.nanmin(x)) if np.isfinite(x).any() else math.nan


def choose(scores: dict[str, list[dict]]) -> str:
    """The candidate with the largest fraction of seeds meeting the targets, ties broken by the mean reward."""
    return max(scores, key=lambda c: (np.mean([s["meets"] for s in scores[c]]), np.mean([s["reward"] for s in scores[c]])))


def clopper_pearson(k: int, n: int, alpha: float = 0.05) -> tuple[float, float]:
    """The exact two-sided (1 - alpha) interval of a binomial proportion, k successes in n trials."""
    from scipy import stats  # noqa: PLC0415 (defers scipy: only the report needs it)

    lo = 0.0 if k == 0 else float(stats.beta.ppf(alpha / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1 - alpha / 2, k + 1, n - k))
    return lo, hi


def run_recipe(cfg: RecipeConfig, quiet: bool = False) -> RecipeResult:
    """Search (unless `cfg.recipe` names the recipe), then validate on the held-out seeds, then write the outputs.
    With `cfg.stop_after_s` or on a signal, stops starting work and returns what is left; the same call continues."""
    timing = Timing(cfg.out)
    search = search_parts(cfg)
    if search:
        left = drive(search, cfg.stop_after_s, quiet, timing=timing)
        if left.any:
            return RecipeResult(left)
    scores = {c: seed_results(p) for c, p in zip(cfg.candidates, search)}
    if cfg.search_only:
        atomic_write_json(pathlib.Path(cfg.out) / "search.json", scores)
        return RecipeResult(Left(0, 0, ""), choose(scores))
    recipe = cfg.recipe or choose(scores)
    heldout = heldout_parts(cfg, recipe)
    left = drive(heldout, cfg.stop_after_s, quiet, timing=timing)
    if left.any:
        return RecipeResult(left, recipe)
    held = {c: seed_results(p) for c, p in zip([recipe, BASELINE], heldout)}
    write_outputs(cfg, scores, recipe, held, read_timing(cfg.out))
    met = sum(s["meets"] for s in held[recipe])
    return RecipeResult(Left(0, 0, ""), recipe, met, len(held[recipe]))


def _recorded_out(out) -> str:
    """The output folder as the record names it: from the repository root where it lies inside, else by its name
    (no machine path)."""
    path = pathlib.Path(out).resolve()
    return str(path.relative_to(REPO_ROOT)) if path.is_relative_to(REPO_ROOT) else path.name


def write_outputs(cfg: RecipeConfig, scores: dict, recipe: str, held: dict, timing: dict) -> None:
    out = pathlib.Path(cfg.out)
    head = ["recipe", "seeds meeting", "reward", "success", "survival [%]", "training survival, last 50 it (min)",
            "final learning rate", "final action std", "training [s]"]
    rows = [[c, f"{sum(s['meets'] for s in v)} of {len(v)}", ms([s["reward"] for s in v], 2),
             ms([s["success"] for s in v], 3), percent([s["survival"] for s in v]),
             ms([s["tail_survival_min"] for s in v], 3), ms([s["final_learning_rate"] for s in v], 5),
             ms([s["final_action_std"] for s in v], 3), ms([s["train_s"] for s in v], 0)]
            for c, v in {**scores, **{f"{c} (held-out)": v for c, v in held.items()}}.items()]
    search_md, search_csv = table(head, rows)
    atomic_write_text(out / "search.csv", search_csv)
    seed_head = ["recipe", "seed", "reward", "success", "survival [%]", "meets", "training [s]"]
    seed_rows = [[c, s["seed"], f"{s['reward']:.2f}", f"{s['success']:.3f}", f"{100 * s['survival']:.1f}",
                  "yes" if s["meets"] else "no", f"{s['train_s']:.0f}"] for c, v in held.items() for s in v]
    heldout_md, heldout_csv = table(seed_head, seed_rows)
    atomic_write_text(out / "heldout.csv", heldout_csv)
    lines = []
    for c, v in held.items():
        k, n = sum(s["meets"] for s in v), len(v)
        lo, hi = clopper_pearson(k, n)
        lines.append(f"- {c}: {k} of {n} held-out seeds meet the targets; 95 % Clopper-Pearson interval of the share "
                     f"{lo:.2f}-{hi:.2f}; training {np.mean([s['train_s'] for s in v]):.0f} s per run (the PPO loop)")
    record = {"rule": __doc__.split("The rule, stated in the output: ")[1].strip(), "candidates": CANDIDATES,
              "search": scores, "recipe": recipe, "heldout": held, "commit": short_revision(),
              "config": {**dataclasses.asdict(cfg), "out": _recorded_out(cfg.out)}}
    atomic_write_json(out / "recipe.json", record)
    text = "\n".join([
        "# A training recipe for every seed", "",
        f"Generated by `scripts/recipe_search.py` at commit {short_revision()}. Machine: {machines(timing)}.", "",
        f"{cfg.curriculum.title()} PPO, {cfg.budget_env_steps:,} env-steps at {cfg.num_envs:,} environments per run; "
        f"each seed's policy evaluated on the hard static setting, {cfg.runs} x {cfg.episodes} episodes. Search "
        f"seeds {', '.join(map(str, cfg.search_seeds)) or 'none (recipe given)'}; held-out seeds "
        f"{', '.join(map(str, cfg.heldout_seeds))}.", "",
        f"Targets: hard static survival >= {100 * TARGET_SURVIVAL:g} % and success >= {TARGET_SUCCESS:g}. Rule: the "
        "recipe is the candidate with the largest fraction of search seeds meeting both, ties broken by the mean "
        "reward. Mean +- std over seeds.", "",
        "## The grid", "",
        md_table(["candidate", "TrainConfig overrides"], [[c, json.dumps(CANDIDATES[c]) or "{}"] for c in
                                                          dict.fromkeys([*cfg.candidates, recipe, BASELINE])]), "",
        "## Search and held-out results", "", search_md, "",
        f"Chosen recipe: **{recipe}**.", "", *lines, "",
        "## Held-out seeds", "", heldout_md, "",
        "## Parts", "", parts_table(timing), "",
    ])
    atomic_write_text(out / "recipe.md", text)
