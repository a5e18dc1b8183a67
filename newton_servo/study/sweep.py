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
import pathlib
import time

import numpy as np

from newton_servo.rl.train_config import PPOConfig, iterations_per_rank, load_run_config
from newton_servo.runio import RunError, atomic_write_text, short_revision
from newton_servo.study.driver import Left, Part, check_finished_work, drive
from newton_servo.study.evaluations import saved_episodes
from newton_servo.study.jobs import (
    BUDGET_DIR,
    DIRECT,
    StudyConfig,
    SweepConfig,
    budget_study,
    eval_path,
    run_dir,
    saved_seeds,
    static_evals,
)
from newton_servo.study.record import Timing, machines, parts_table, read_timing
from newton_servo.study.report import save_figure
from newton_servo.study.stats import ALPHA, ms, percent, table, welch_less

CONVERGED_GAP_PCT = 2.0
"""A budget counts as converged when its mean static reward is within this much [%] of the best budget's."""
@dataclasses.dataclass(frozen=True)
class SweepResult:
    """What a call of `run_sweep` (or `report_only`) did: the work it left, or, with none left, the outputs."""

    left: Left
    converged: int | None = None
    """The smallest converged budget [env-steps] (None where none is)."""
    rows: tuple = ()


def sweep_parts(cfg: SweepConfig) -> list[Part]:
    """One part per budget, smallest first (so that a partial sweep has its small budgets done): Direct PPO's seeds
    and their static evaluations."""
    subs = [budget_study(cfg, b) for b in sorted(cfg.budgets)]
    return [Part(sub, [DIRECT.run(s) for s in range(cfg.seeds)], static_evals(sub),
                 label=f"budget {sub.budget_env_steps:,} env-steps: ") for sub in subs]


def run_sweep(cfg: SweepConfig, quiet: bool = False) -> SweepResult:
    """Train what is missing, evaluate what is missing, then write the table, figure and summary. With
    `cfg.stop_after_s`, or on SIGTERM, stops starting work and returns the work left; the same call again continues."""
    left = drive(sweep_parts(cfg), cfg.stop_after_s, quiet, timing=Timing(cfg.out))
    if left.any:
        return SweepResult(left)
    return write_outputs(cfg, read_timing(cfg.out))


def report_only(cfg: SweepConfig) -> SweepResult:
    """Rewrite the table, figure and summary of a finished sweep from its files, training and evaluating nothing."""
    parts = sweep_parts(cfg)
    check_finished_work(parts)
    missing = [f"{p.cfg.budget_env_steps:,} seed {job.seed}" for p in parts for job in p.evals
               if not eval_path(p.cfg, job).is_file()]
    if missing:
        raise RunError(f"{cfg.out} is not a finished sweep (no evaluation for budget {', '.join(missing)}): run "
                       "budget_sweep.py without --report-only")
    return write_outputs(cfg, read_timing(cfg.out))


def saved_sweep(out: str) -> SweepConfig:
    """The settings of the sweep in `out`, from its budget_<env-steps> folders and the runs and evaluations of the
    first (RunError if none)."""
    dirs = sorted(p for p in pathlib.Path(out).glob(f"{BUDGET_DIR}*")
                  if p.is_dir() and p.name.removeprefix(BUDGET_DIR).isdigit())
    if not dirs:
        raise RunError(f"{out} has no {BUDGET_DIR}<env-steps> folders: nothing to report")
    budgets = tuple(int(p.name.removeprefix(BUDGET_DIR)) for p in dirs)
    first = [StudyConfig(out=str(p)) for p in dirs if run_dir(StudyConfig(out=str(p)), DIRECT.run(0)).is_dir()]
    if not first:
        raise RunError(f"{out} has no trained runs: nothing to report")
    sub = first[0]
    return SweepConfig(out=out, budgets=budgets, num_envs=load_run_config(run_dir(sub, DIRECT.run(0))).env.num_envs,
                       seeds=saved_seeds(sub), episodes=saved_episodes(sub, static_evals(sub)[0]))


def budget_values(cfg: SweepConfig, budget: int, metric: str) -> np.ndarray:
    """Per-seed static `metric` of the policies trained with `budget`."""
    sub = budget_study(cfg, budget)
    return np.array([json.loads(eval_path(sub, job).read_text())["metrics"][metric]["mean"] for job in static_evals(sub)])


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


def iterations(cfg: SweepConfig, budget: int) -> int:
    """PPO iterations of a run with `budget` env-steps (in one process, as the sweep trains)."""
    return iterations_per_rank(budget, cfg.num_envs, PPOConfig().num_steps_per_env)


def sweep_table(cfg: SweepConfig) -> tuple[str, str, int | None, list]:
    """(Markdown, CSV, the smallest converged budget, rows) of the sweep's table, from its evaluations."""
    budgets = sorted(cfg.budgets)
    rewards = {b: budget_values(cfg, b, "reward") for b in budgets}
    smallest, per = converged_budget(rewards)
    header = ["budget [env-steps]", "iterations", "reward", "success", "survival [%]", "centre error",
              "depth error [m]", "gap to best [%]", "p (lower than best)", "converged"]
    rows = []
    for b in budgets:
        v = lambda m, b=b: budget_values(cfg, b, m)  # noqa: E731
        gap, p, ok = per[b]
        rows.append([f"{b:,}", str(iterations(cfg, b)), ms(rewards[b], 2), ms(v("success"), 4), percent(v("survival")),
                     ms(v("center_error"), 4), ms(v("depth_error"), 4), f"{gap:.2f}",
                     "-" if gap == 0 and p == 1.0 else f"{p:.3g}", "yes" if ok else "no"])
    md, csv_text = table(header, rows)
    return md, csv_text, smallest, rows


def write_outputs(cfg: SweepConfig, timing: dict) -> SweepResult:
    budgets = sorted(cfg.budgets)
    md, csv_text, smallest, rows = sweep_table(cfg)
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
        answer = f"**{smallest:,} env-steps** ({iterations(cfg, smallest)} iterations at {cfg.num_envs:,} environments)"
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
    return SweepResult(Left(0, 0, ""), smallest, tuple(rows))


def plot_sweep(cfg: SweepConfig, path: pathlib.Path) -> None:
    import matplotlib  # noqa: PLC0415 (defers matplotlib: only a finished sweep draws)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415 (after choosing the headless backend)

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
