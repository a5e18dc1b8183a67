"""Direct PPO against its training budget (SPEC 5: the budget is the smallest that lets Direct PPO converge,
measured).

Direct PPO (full observation) is trained at each budget for `seeds` seeds and each policy is evaluated on the
hard static setting with the study's protocol. Each budget is a folder in the study's layout, so the sweep is
resumable as the study is (a finished run or evaluation is skipped, a killed run resumes), and its runs can be
trained several at once on a GPU:

    <out>/budget_<env-steps>/runs/direct-full-s<seed>/      <out>/budget_<env-steps>/evals/...__static.json
    <out>/budget_sweep.md, .csv, .png                       <out>/timing.json

The rule for 'converged', stated in the output: a budget B is converged when its static reward is within
CONVERGED_GAP_PCT of the best budget's mean and is not shown lower than the best's (one-sided Welch test at
ALPHA), and so is every larger budget; the converged budget is the smallest such B.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import time

import numpy as np

from newton_servo.config import REPO_ROOT
from newton_servo.runio import RunError, atomic_write_text, short_revision
from newton_servo.study import (
    check_run_settings,
    read_timing,
    record_eval_part,
    run_done,
    stop_on_signals,
    study_signals,
    train_all,
    write_timing,
)
from newton_servo.study_eval import check_finished_evals, eval_done, run_evaluations, saved_episodes
from newton_servo.study_jobs import Deadline, StudyConfig, log, run_name, saved_seeds
from newton_servo.study_record import machines, parts_table
from newton_servo.study_report import save_figure
from newton_servo.study_stats import ALPHA, finite, ms, percent, table

CONVERGED_GAP_PCT = 2.0
"""A budget counts as converged when its mean static reward is within this much [%] of the best budget's."""
STEPS_PER_ENV = 24
"""PPO steps per environment and iteration (SPEC 5): the smallest budget is one iteration of these."""


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    out: str = str(REPO_ROOT / "results" / "budget_sweep")
    budgets: tuple[int, ...] = (1_000_000, 2_000_000, 4_000_000, 8_000_000)
    """Training budgets [env-steps], each trained for every seed."""
    seeds: int = 5
    num_envs: int = 1024
    device: str = "cpu"
    episodes: int = 200
    """Episodes of each policy's evaluation on the hard static setting (the study's protocol)."""
    jobs: int = 1
    """Training runs at once (several fit on one GPU; on a CPU keep 1)."""
    stop_after_s: float | None = None
    """Start no training run or evaluation after this many seconds [s]; None: run to the end."""

    def __post_init__(self):
        if not self.budgets or len(set(self.budgets)) != len(self.budgets):
            raise RunError(f"the sweep needs distinct budgets, got {list(self.budgets)}")
        smallest = self.num_envs * STEPS_PER_ENV
        if min(self.budgets) < smallest:
            raise RunError(f"budget {min(self.budgets):,} env-steps is less than one PPO iteration at "
                           f"{self.num_envs:,} environments ({smallest:,} env-steps)")
        if self.seeds < 2:
            raise RunError("the sweep compares budgets over seeds: it needs at least 2 seeds")


def budget_study(cfg: SweepConfig, budget: int) -> StudyConfig:
    """The study-layout folder of one budget: its runs and evaluations."""
    return StudyConfig(out=str(pathlib.Path(cfg.out) / f"budget_{budget}"), seeds=cfg.seeds, budget_env_steps=budget,
                       num_envs=cfg.num_envs, device=cfg.device, episodes=cfg.episodes, jobs=cfg.jobs)


def _static_evals(sub: StudyConfig) -> list[tuple[str, str]]:
    return [(run_name("direct", "full", s), "static") for s in range(sub.seeds)]


def run_sweep(cfg: SweepConfig, quiet: bool = False) -> dict:
    """Train what is missing (smallest budget first, so that a partial sweep has its small budgets done), evaluate
    what is missing, then write the table, figure and summary. With `cfg.stop_after_s`, or on SIGTERM, stops
    starting work and returns {"left": {...}}; the same call again continues."""
    out = pathlib.Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    timing_path = out / "timing.json"
    timing = read_timing(out)
    subs = [budget_study(cfg, b) for b in sorted(cfg.budgets)]
    for sub in subs:  # before any training: a mismatch is an error now, not after hours
        for s in range(cfg.seeds):
            check_run_settings(sub, pathlib.Path(sub.out) / "runs" / run_name("direct", "full", s))
        check_finished_evals(sub)
    deadline = Deadline.after(cfg.stop_after_s)
    procs: set = set()
    train_left = 0
    with stop_on_signals(deadline, procs, study_signals(cfg.jobs)):
        for sub in subs:
            jobs = [("direct", "full", s) for s in range(cfg.seeds)
                    if not run_done(pathlib.Path(sub.out) / "runs" / run_name("direct", "full", s))]
            if jobs:
                log(f"budget {sub.budget_env_steps:,} env-steps: {len(jobs)} of {cfg.seeds} runs to train "
                    f"({min(cfg.jobs, len(jobs))} at once, on {cfg.device})")
                train_left += train_all(sub, jobs, quiet, deadline, procs, timing, timing_path, beside=False)
        if not train_left:
            t1, done = time.time(), 0
            for sub in subs:
                done += run_evaluations(sub, quiet, deadline, only=_static_evals(sub))[1]
            record_eval_part(timing, subs[0], (time.time() - t1, done, 0, 0))
        write_timing(timing_path, timing)
    eval_left = sum(not eval_done(sub, a, c) for sub in subs for a, c in _static_evals(sub))
    if train_left or eval_left:
        return {"left": {"train": train_left, "eval": eval_left, "why": "signal" if deadline.stop.is_set() else "time"}}
    return write_outputs(cfg, timing)


def report_only(cfg: SweepConfig) -> dict:
    """Rewrite the table, figure and summary of a finished sweep from its files, training and evaluating nothing."""
    subs = [budget_study(cfg, b) for b in sorted(cfg.budgets)]
    for sub in subs:
        for s in range(cfg.seeds):
            check_run_settings(sub, pathlib.Path(sub.out) / "runs" / run_name("direct", "full", s))
        check_finished_evals(sub)
    missing = [f"{sub.budget_env_steps:,} seed {s}" for sub in subs for s in range(cfg.seeds)
               if not (pathlib.Path(sub.out) / "evals" / f"{run_name('direct', 'full', s)}__static.json").is_file()]
    if missing:
        raise RunError(f"{cfg.out} is not a finished sweep (no evaluation for budget {', '.join(missing)}): run "
                       "budget_sweep.py without --report-only")
    return write_outputs(cfg, read_timing(cfg.out))


def saved_sweep(out: str) -> tuple[tuple[int, ...], int, int, int]:
    """(budgets, environments, seeds, episodes) of the sweep in `out`, from its budget_<env-steps> folders and the
    runs and evaluations of the first (RunError if none)."""
    from newton_servo.train import load_run_config  # noqa: PLC0415

    dirs = sorted(p for p in pathlib.Path(out).glob("budget_*") if p.is_dir() and p.name[7:].isdigit())
    if not dirs:
        raise RunError(f"{out} has no budget_<env-steps> folders: nothing to report")
    budgets = tuple(int(p.name[7:]) for p in dirs)
    first = [p / "runs" / run_name("direct", "full", 0) for p in dirs if (p / "runs" / "direct-full-s0").is_dir()]
    if not first:
        raise RunError(f"{out} has no trained runs: nothing to report")
    episodes = saved_episodes(first[0].parent.parent, first[0].name)
    return budgets, load_run_config(first[0]).env.num_envs, saved_seeds(first[0].parent), episodes


def budget_values(cfg: SweepConfig, budget: int, metric: str) -> np.ndarray:
    """Per-seed static `metric` of the policies trained with `budget`."""
    sub = budget_study(cfg, budget)
    path = lambda s: pathlib.Path(sub.out) / "evals" / f"{run_name('direct', 'full', s)}__static.json"  # noqa: E731
    return np.array([json.loads(path(s).read_text())["metrics"][metric]["mean"] for s in range(cfg.seeds)])


def welch_less(a, b) -> float:
    """One-sided p-value of Welch's t-test that mean(a) < mean(b); NaN with fewer than two finite values a side."""
    from scipy import stats  # noqa: PLC0415

    a, b = finite(a), finite(b)
    if a.size < 2 or b.size < 2:
        return math.nan
    if np.allclose(a.std(), 0) and np.allclose(b.std(), 0):
        return 0.0 if a.mean() < b.mean() else 1.0
    return float(stats.ttest_ind(a, b, equal_var=False, alternative="less").pvalue)


def converged_budget(rewards: dict[int, np.ndarray]) -> tuple[int | None, dict[int, tuple[float, float, bool]]]:
    """The smallest converged budget (None where even the largest is not) and, per budget, (gap to the best mean
    [%], one-sided p that it is lower than the best, whether it passes both tests). See the module's rule."""
    best = max(rewards, key=lambda b: float(np.mean(rewards[b])))
    best_mean = float(np.mean(rewards[best]))
    per = {}
    for b, r in rewards.items():
        gap = 100.0 * (best_mean - float(np.mean(r))) / abs(best_mean)
        p = 1.0 if b == best else welch_less(r, rewards[best])
        per[b] = (gap, p, gap <= CONVERGED_GAP_PCT and not p < ALPHA)
    smallest = None
    for b in sorted(rewards, reverse=True):  # from the largest down, while each passes
        if not per[b][2]:
            break
        smallest = b
    return smallest, per


def write_outputs(cfg: SweepConfig, timing: dict) -> dict:
    budgets = sorted(cfg.budgets)
    rewards = {b: budget_values(cfg, b, "reward") for b in budgets}
    smallest, per = converged_budget(rewards)
    iters = {b: math.ceil(b / (cfg.num_envs * STEPS_PER_ENV)) for b in budgets}
    header = ["budget [env-steps]", "iterations", "reward", "success", "survival [%]", "centre error",
              "depth error [m]", "gap to best [%]", "p (lower than best)", "converged"]
    rows = []
    for b in budgets:
        v = lambda m, b=b: budget_values(cfg, b, m)  # noqa: E731
        gap, p, ok = per[b]
        rows.append([f"{b:,}", str(iters[b]), ms(rewards[b], 2), ms(v("success"), 4), percent(v("survival")),
                     ms(v("center_error"), 4), ms(v("depth_error"), 4), f"{gap:.2f}",
                     "-" if gap == 0 and p == 1.0 else f"{p:.3g}", "yes" if ok else "no"])
    md, csv_text = table(header, rows)
    out = pathlib.Path(cfg.out)
    atomic_write_text(out / "budget_sweep.csv", csv_text)
    plot_sweep(cfg, out / "budget_sweep.png")
    if smallest is None:
        answer = ("none: the largest budget's reward is below the best budget's by more than the bound or shown lower, "
                  "so the reward has not settled across these budgets")
    elif smallest == budgets[-1]:
        answer = (f"only the largest budget, {smallest:,} env-steps, passes the rule: a larger one may still do "
                  "better, so convergence is not shown")
    else:
        answer = f"**{smallest:,} env-steps** ({iters[smallest]} iterations at {cfg.num_envs:,} environments)"
    text = "\n".join([
        "# Direct PPO against its training budget",
        "",
        f"Generated {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by `scripts/budget_sweep.py` at commit "
        f"{short_revision()}. Machine: {machines(timing)}.",
        "",
        f"Direct PPO (full observation, {cfg.num_envs:,} environments) trained at each budget for {cfg.seeds} seeds; "
        f"each policy evaluated on the hard static setting, {cfg.episodes} episodes (the study's protocol). Mean +- "
        "std over seeds.",
        "",
        md,
        "",
        f"Rule: a budget is converged when its mean static reward is within {CONVERGED_GAP_PCT:g} % of the best "
        f"budget's and a one-sided Welch t-test over seeds does not show it lower (alpha = {ALPHA}), and every larger "
        "budget is converged too. With few seeds the test has little power, so the gap bound does most of the work.",
        "",
        f"Smallest converged budget: {answer}.",
        "",
        "![reward, success and survival against the budget](budget_sweep.png)",
        "",
        "## Parts",
        "",
        parts_table(timing),
        "",
    ])
    atomic_write_text(out / "budget_sweep.md", text)
    return {"converged": smallest, "rows": rows}


def plot_sweep(cfg: SweepConfig, path: pathlib.Path) -> None:
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    budgets = sorted(cfg.budgets)
    x = np.array(budgets, dtype=np.float64) / 1e6
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for ax, (metric, title, scale) in zip(axes, [("reward", "(a) static reward", 1.0),
                                                 ("success", "(b) successful-step rate", 1.0),
                                                 ("survival", "(c) survival [%]", 100.0)]):
        vals = np.array([budget_values(cfg, b, metric) for b in budgets]) * scale  # [budget, seed]
        for s in range(vals.shape[1]):
            ax.scatter(x, vals[:, s], s=12, color="0.6", zorder=2)
        ax.errorbar(x, vals.mean(axis=1), yerr=vals.std(axis=1, ddof=1), marker="o", capsize=4, zorder=3)
        ax.set_xscale("log")
        ax.set_xticks(x, [f"{v:g}" for v in x])
        ax.minorticks_off()
        ax.set_xlabel("budget [M env-steps]")
        ax.set_title(title)
    fig.suptitle(f"Direct PPO against its budget: mean and one std over {cfg.seeds} seeds (grey: each seed)")
    save_figure(fig, path)
