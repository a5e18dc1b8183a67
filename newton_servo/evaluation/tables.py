"""Evaluation results as a person reads them: 'mean +- std' over runs, a Markdown table of the SPEC 4 metrics."""

from __future__ import annotations

import math

from newton_servo.evaluation.protocol import METRICS

METRIC_LABELS = {
    "reward": "reward",
    "episode_length": "episode length",
    "center_error": "centre error",
    "depth_error": "depth error [m]",
    "visibility": "visibility",
    "success": "success",
    "survival": "survival",
    "lock": "lock",
    "reacquire_rate": "re-acquired <= T",
    "reacquire_time_s": "re-acquire time (s)",
}


def with_runs_kept(text: str, kept: int, total: int) -> str:
    """`text`, followed by how many runs it is over where some were left out as non-finite."""
    return f"{text} ({kept} of {total} runs)" if kept < total else text


def fmt(mean: float, std: float, digits: int, runs=()) -> str:
    """'mean +- std' over the finite values of `runs`."""
    if not math.isfinite(mean):
        return "n/a"
    return with_runs_kept(f"{mean:.{digits}f} +- {std:.{digits}f}", sum(math.isfinite(v) for v in runs), len(runs))


DIGITS = {"reward": 2, "episode_length": 1, "center_error": 4, "depth_error": 4, "visibility": 3, "success": 4,
          "survival": 3, "lock": 3, "reacquire_rate": 3, "reacquire_time_s": 2}


def format_table(results: dict[str, dict], metrics=METRICS) -> str:
    """A Markdown table: one row per agent, one column per metric (mean +- std over runs)."""
    head = "| agent | " + " | ".join(METRIC_LABELS[m] for m in metrics) + " |"
    rule = "|---|" + "---|" * len(metrics)
    rows = [head, rule]
    for name, res in results.items():
        cells = [fmt(s["mean"], s["std"], DIGITS[m], s.get("runs", ())) for m, s in ((m, res["metrics"][m]) for m in metrics)]
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(rows)
