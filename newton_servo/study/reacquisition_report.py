"""The re-acquisition study's outputs from its files: `results.csv` (every agent, condition and metric, per seed),
`tables.md`, `reacquisition.png` and `REPORT.md` with the issue's targets counted over seeds."""

from __future__ import annotations

import csv
import io
import json
import math
import pathlib

import numpy as np

from newton_servo.runio import atomic_write_bytes, atomic_write_text
from newton_servo.study.reacquisition import (
    AGENT,
    AGENTS,
    CONDITION,
    CONDITIONS,
    LOSS_EVENTS,
    ReacquisitionConfig,
    agent_run,
    eval_path,
)

METRICS = ("reward", "success", "survival", "lock", "reacquire_rate", "reacquire_time_s")
LOSS_CONDITIONS = ("occlusion0.5", "occlusion1", "occlusion2", "jump")
MEMORY_AGENTS = ("memory", "gru")


def load(cfg: ReacquisitionConfig) -> dict:
    """{(agent, condition, metric): [value per seed]} from the evaluation files."""
    out = {}
    for agent in AGENTS:
        for cond in CONDITIONS:
            for seed in range(cfg.seeds):
                m = json.loads(eval_path(cfg, agent.name, seed, cond.name).read_text())["metrics"]
                for key in METRICS:
                    out.setdefault((agent.name, cond.name, key), []).append(float(m[key]["mean"]))
    return out


def cell(values, digits: int = 3) -> str:
    v = np.array([x for x in values if math.isfinite(x)])
    if v.size == 0:
        return "n/a"
    text = f"{v.mean():.{digits}f} +- {v.std(ddof=1) if v.size > 1 else 0.0:.{digits}f}"
    return text + (f" ({v.size} of {len(values)})" if v.size < len(values) else "")


def table(data: dict, metric: str, conditions, digits: int = 3) -> str:
    head = "| agent | " + " | ".join(CONDITION[c].title for c in conditions) + " |"
    rows = [head, "|---|" + "---|" * len(conditions)]
    for agent in AGENTS:
        rows.append(f"| {agent.title} | " + " | ".join(cell(data[(agent.name, c, metric)], digits) for c in conditions)
                    + " |")
    return "\n".join(rows)


def training_speed(cfg: ReacquisitionConfig, name: str) -> list[tuple[float, float]]:
    """(training wall-clock [s], env-steps/s) of each seed's run, from its curves (collection + update times)."""
    out = []
    for seed in range(cfg.seeds):
        with open(agent_run(cfg, AGENT[name], seed) / "curves.csv") as f:
            rows = list(csv.DictReader(f))
        seconds = sum(float(r["collect_s"]) + float(r["learn_s"]) for r in rows)
        out.append((seconds, float(rows[-1]["env_steps"]) / seconds))
    return out


def targets(data: dict, seeds: int) -> list[str]:
    """The issue's targets, counted over seeds."""
    lines = []
    for name in MEMORY_AGENTS:
        rate = {c: data[(name, c, "reacquire_rate")] for c in ("occlusion1", "jump")}
        both = [rate["occlusion1"][s] >= 0.9 and rate["jump"][s] >= 0.9 for s in range(seeds)]
        gain = [data[(name, "jump", "reacquire_rate")][s] - data[("visual12", "jump", "reacquire_rate")][s]
                for s in range(seeds)]
        lock = [data[(name, "decoy_nearest", "lock")][s] >= 0.95 for s in range(seeds)]
        lines += [
            f"- **{AGENT[name].title}**: re-acquires >= 90 % within 2 s after a 1 s occlusion and after a jump on "
            f"{sum(both)} of {seeds} seeds; beats the 12-D policy on jumps by >= 20 points on "
            f"{sum(g >= 0.2 for g in gain)} of {seeds} (by {np.mean(gain) * 100:+.1f} points on average); holds lock "
            f">= 0.95 through the decoy crossing with `nearest` on {sum(lock)} of {seeds}.",
        ]
    return lines


def figure(cfg: ReacquisitionConfig, data: dict) -> bytes:
    import matplotlib  # noqa: PLC0415 (defers matplotlib)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415 (after choosing the headless backend)

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    decoys = ("decoy_nearest", "decoy_merged")
    width = 0.8 / len(AGENTS)
    for i, agent in enumerate(AGENTS):
        for ax, metric, cs in ((axes[0], "reacquire_rate", LOSS_CONDITIONS), (axes[1], "lock", decoys)):
            vals = [np.nanmean(data[(agent.name, c, metric)]) for c in cs]
            ax.bar(np.arange(len(cs)) + i * width, vals, width, label=agent.title)
            ax.set_xticks(np.arange(len(cs)) + 0.4 - width / 2, [CONDITION[c].title for c in cs], fontsize=8)
    axes[0].set_ylabel("re-acquired within 2 s")
    axes[1].set_ylabel("lock (cue on the true target)")
    axes[0].axhline(0.9, color="k", lw=0.8, ls="--")
    axes[1].axhline(0.95, color="k", lw=0.8, ls="--")
    axes[1].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"Re-acquisition study, {cfg.seeds} seeds (mean over seeds)")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def write_outputs(cfg: ReacquisitionConfig) -> list[pathlib.Path]:
    out = pathlib.Path(cfg.out)
    data = load(cfg)
    rows = ["agent,condition,metric,mean,std," + ",".join(f"seed{s}" for s in range(cfg.seeds))]
    for (agent, cond, metric), vals in data.items():
        v = np.array([x for x in vals if math.isfinite(x)])
        rows.append(",".join([agent, cond, metric, f"{v.mean():.6g}" if v.size else "nan",
                              f"{v.std(ddof=1):.6g}" if v.size > 1 else "nan", *(f"{x:.6g}" for x in vals)]))
    atomic_write_text(out / "results.csv", "\n".join(rows) + "\n")
    everything = [c.name for c in CONDITIONS]
    speed = {name: training_speed(cfg, name) for name in ("cnn", "visual12_small", "visual12")}
    pixels = ["| agent | budget (env-steps) | training time [s] | env-steps/s | reward (static) | success (static) |",
              "|---|---|---|---|---|---|"]
    for name in speed:
        budget = cfg.cnn_budget_env_steps if AGENT[name].small_budget else cfg.budget_env_steps
        secs, rate = zip(*speed[name], strict=True)
        pixels.append(f"| {AGENT[name].title} | {budget:,} | {cell(secs, 0)} | {cell(rate, 0)} | "
                      f"{cell(data[(name, 'static', 'reward')], 2)} | {cell(data[(name, 'static', 'success')])} |")
    tables = "\n\n".join([
        "## Re-acquired within 2 s of a loss (share of losses)\n\n" + table(data, "reacquire_rate", LOSS_CONDITIONS),
        "## Mean time to re-acquire [s]\n\n" + table(data, "reacquire_time_s", LOSS_CONDITIONS, 2),
        "## Lock (share of visible steps with the cue on the true target)\n\n"
        + table(data, "lock", ("decoy_merged", "decoy_nearest", "clutter5", "clutter20")),
        "## Success (share of steps visible, centred and at depth)\n\n" + table(data, "success", everything),
        "## Survival\n\n" + table(data, "survival", everything),
        "## Pixels against cues (hard static task)\n\n" + "\n".join(pixels),
    ])
    atomic_write_text(out / "tables.md", tables + "\n")
    atomic_write_bytes(out / "reacquisition.png", figure(cfg, data))
    study = json.loads((out / "study.json").read_text())
    events = ", ".join(f"{k.split('.')[-1]}={v}" for k, v in LOSS_EVENTS)
    report = "\n".join([
        "# Re-acquisition study (issue 27)",
        "",
        f"{cfg.seeds} seeds; learned agents on the Visual curriculum with {cfg.num_envs:,} environments, "
        f"{cfg.budget_env_steps:,} env-steps per run (the CNN and its 12-D reference: {cfg.cnn_budget_env_steps:,} "
        f"with {cfg.cnn_num_envs:,} environments); trained and evaluated on {study.get('machine', 'an unrecorded machine')} ({cfg.device}). "
        f"Loss events in training (memory, GRU): {events}. "
        f"Each evaluation: {cfg.episodes} episodes, hard static task, seed k on episode set 1000 + k for every agent; "
        "the classical controllers search on loss (`SearchConfig`).",
        "",
        "## Targets",
        "",
        *targets(data, cfg.seeds),
        "",
        "A loss counts as re-acquired when the cue is back on the target within 2 s of the loss (the issue's "
        "measure). A 2 s occlusion fills that window: it is re-acquired within it only at the very step the occluder "
        "leaves, so its column says who is on the target the instant it reappears, not who finds it.",
        "",
        tables,
        "",
        "![re-acquisition](reacquisition.png)",
        "",
        "Regenerate: `python scripts/reacquisition_study.py --report-only`.",
    ])
    atomic_write_text(out / "REPORT.md", report + "\n")
    return [out / n for n in ("results.csv", "tables.md", "reacquisition.png", "REPORT.md")]
