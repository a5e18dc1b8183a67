"""Per-run values of a finished study and the statistics its tables and claims use (SPEC 7).

A learned method's runs are its training seeds (one evaluation run each); a classical controller's runs are
evaluation seeds. A change from the static setting is computed per run and paired by seed, then averaged:
    dR = mean over runs of 100 (R_cond - R_static) / |R_static|   [%]
(the paper divides the mean rewards instead).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math

import numpy as np

from newton_servo.evaluation.tables import with_runs_kept
from newton_servo.study.jobs import EvalJob, Method, StudyConfig, eval_path

ALPHA = 0.05
"""Significance level of every test in the report."""


def run_values(cfg: StudyConfig, method: Method, cond: str, metric: str) -> np.ndarray:
    """Per-run values: a learned method's seeds (one evaluation each), a controller's evaluation seeds."""
    if method.classical:
        data = json.loads(eval_path(cfg, EvalJob(method, cond)).read_text())
        return np.array(data["metrics"][metric]["runs"], dtype=np.float64)
    vals = []
    for s in range(cfg.seeds):
        data = json.loads(eval_path(cfg, EvalJob(method, cond, s)).read_text())
        vals.append(data["metrics"][metric]["mean"])
    return np.array(vals, dtype=np.float64)


def delta_pct(cfg: StudyConfig, method: Method, cond: str, base: str = "static", metric: str = "reward") -> np.ndarray:
    """Per-run relative change of `metric` from `base` to `cond` [%], paired by seed."""
    a, b = run_values(cfg, method, cond, metric), run_values(cfg, method, base, metric)
    return 100.0 * (a - b) / np.abs(b)


def delta(cfg: StudyConfig, method: Method, cond: str, metric: str, base: str = "static") -> np.ndarray:
    """Per-run change of `metric` from `base` to `cond` (in its own unit), paired by seed."""
    return run_values(cfg, method, cond, metric) - run_values(cfg, method, base, metric)


def finite(x) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64).ravel()
    return x[np.isfinite(x)]


def fmean(x) -> float:
    """Mean over the finite values (NaN if none): the number a table cell shows."""
    x = finite(x)
    return float(x.mean()) if x.size else math.nan


@dataclasses.dataclass(frozen=True)
class Stat:
    """Mean and std over runs (non-finite values dropped), as Markdown text ('90.59 +- 3.48') and as two numeric
    CSV columns. `fmt` formats the mean ({m}), `unit` follows the std; one run shows its value alone."""

    mean: float
    std: float
    digits: int
    fmt: str = "{m:.{d}f}"
    unit: str = ""
    dropped: int = 0  # runs left out as non-finite (a metric no step of theirs defined)
    total: int = 0

    @classmethod
    def of(cls, x, digits: int, fmt: str = "{m:.{d}f}", unit: str = "") -> Stat:
        total = np.asarray(x).size
        x = finite(x)
        if x.size == 0:
            return cls(math.nan, math.nan, digits, fmt, unit, total, total)
        return cls(float(x.mean()), float(x.std(ddof=1)) if x.size > 1 else math.nan, digits, fmt, unit,
                   total - x.size, total)

    def __str__(self) -> str:
        if self.mean != self.mean:
            return "n/a"
        kept = self.total - self.dropped
        text = self.fmt.format(m=self.mean, d=self.digits)
        if kept == 1:
            return f"{text}{self.unit} ({'1 run' if self.total == 1 else f'1 of {self.total} runs'})"
        return with_runs_kept(f"{text} +- {self.std:.{self.digits}f}{self.unit}", kept, self.total)


def ms(x, digits: int) -> Stat:
    return Stat.of(x, digits)


def percent(x) -> Stat:
    """A fraction (survival) as percent."""
    return Stat.of(100 * np.asarray(x, dtype=np.float64), 1, unit=" %")


def pct(x) -> Stat:
    """A relative change [%] with its sign; its std is in percentage points."""
    return Stat.of(x, 2, "{m:+.{d}f}", " %")


def signed(x, digits: int) -> Stat:
    return Stat.of(x, digits, "{m:+.{d}f}")


def welch(a, b) -> float:
    """Two-sided p-value of Welch's t-test over the finite values; NaN (no verdict) with fewer than two on
    either side; 1.0 when neither side has spread and the means are equal, 0.0 when they differ."""
    from scipy import stats  # noqa: PLC0415 (defers scipy: only a report needs it)

    a, b = finite(a), finite(b)
    if a.size < 2 or b.size < 2:
        return math.nan
    if np.allclose(a.std(), 0) and np.allclose(b.std(), 0):
        return 1.0 if np.isclose(a.mean(), b.mean()) else 0.0
    return float(stats.ttest_ind(a, b, equal_var=False).pvalue)


def welch_less(a, b) -> float:
    """One-sided p-value of Welch's t-test that mean(a) < mean(b); NaN with fewer than two finite values a side."""
    from scipy import stats  # noqa: PLC0415 (defers scipy)

    a, b = finite(a), finite(b)
    if a.size < 2 or b.size < 2:
        return math.nan
    if np.allclose(a.std(), 0) and np.allclose(b.std(), 0):
        return 0.0 if a.mean() < b.mean() else 1.0
    return float(stats.ttest_ind(a, b, equal_var=False, alternative="less").pvalue)


def tost(x, margin: float) -> float:
    """p-value of the two one-sided t-tests (TOST) that the mean of `x` lies within +-`margin`: below ALPHA, the
    runs show the change to be that small; NaN with fewer than two finite runs; 0.0 / 1.0 without spread."""
    from scipy import stats  # noqa: PLC0415 (defers scipy: only a report needs it)

    x = finite(x)
    if x.size < 2:
        return math.nan
    m, s = float(x.mean()), float(x.std(ddof=1))
    if np.isclose(s, 0.0):
        return 0.0 if abs(m) < margin else 1.0
    se, df = s / math.sqrt(x.size), x.size - 1
    return float(max(stats.t.sf((m + margin) / se, df), stats.t.cdf((m - margin) / se, df)))


def exceeds(x, margin: float) -> float:
    """One-sided p-value that the mean of `x` lies beyond +-`margin` on the side of its sign (below ALPHA: the
    runs show the change to be larger than the margin); NaN with fewer than two finite runs."""
    from scipy import stats  # noqa: PLC0415 (defers scipy: only a report needs it)

    x = finite(x)
    if x.size < 2:
        return math.nan
    m, s = abs(float(x.mean())), float(x.std(ddof=1))
    if np.isclose(s, 0.0):
        return 0.0 if m > margin else 1.0
    return float(stats.t.sf((m - margin) / (s / math.sqrt(x.size)), x.size - 1))


HOLDS, CONTRADICTED, NOT_SHOWN = "holds", "contradicted", "not shown"


def verdict(holds: bool, contradicted: bool, *p_values: float) -> str:
    """'holds' (the runs show it), 'contradicted' (they show the opposite) or 'not shown' (neither at ALPHA), or
    'inconclusive' where a test had too few finite runs (p is NaN)."""
    if any(p != p for p in p_values):
        return "inconclusive (fewer than 2 finite runs)"
    return HOLDS if holds else CONTRADICTED if contradicted else NOT_SHOWN


def md_cell(value) -> str:
    """A Markdown table cell: '|' inside it escaped, so that it stays one cell."""
    return str(value).replace("|", "\\|")


def md_table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(md_cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(md_cell(c) for c in r) + " |" for r in rows])


def table(header: list[str], rows: list[list]) -> tuple[str, str]:
    """Markdown and CSV of one table; a Stat cell is one Markdown cell but two CSV columns (mean, std)."""
    csv_header = []
    for i, h in enumerate(header):
        csv_header += [f"{h} mean", f"{h} std"] if rows and isinstance(rows[0][i], Stat) else [h]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(csv_header)
    for r in rows:
        w.writerow([x for c in r for x in ((_num(c.mean), _num(c.std)) if isinstance(c, Stat) else (c,))])
    return md_table(header, rows), buf.getvalue()


def _num(x: float) -> str:
    return "" if x != x else repr(float(x))
