"""Per-run values of a finished study and the statistics its tables and claims use (SPEC 7).

A learned method's runs are its training seeds (one evaluation run each); a classical controller's runs are
evaluation seeds. A change from the static setting is computed per run and paired by seed, then averaged:
    dR = mean over runs of 100 (R_cond - R_static) / |R_static|   [%]
(the paper divides the mean rewards instead). Two methods' runs are compared pairwise (t-tests on the per-run
differences) where run k of each met the same episode set k (`paired_runs`, from the files), else as two samples
(Welch). Each test (KINDS) reports its power at the observed estimate and spread, and the runs 80 % power needs.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math

import numpy as np

from newton_servo.evaluation.tables import with_runs_kept
from newton_servo.runio import read_json
from newton_servo.study.jobs import EvalJob, Method, StudyConfig, episode_sets, eval_path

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


def run_episode_sets(cfg: StudyConfig, method: Method, cond: str) -> list[tuple[int, ...]] | None:
    """The evaluation seeds behind each per-run value of `method` under `cond`, as its files record them (None where
    one does not)."""
    jobs = [EvalJob(method, cond)] if method.classical else [EvalJob(method, cond, s) for s in range(cfg.seeds)]
    sets = []
    for job in jobs:
        runs, seed = (read_json(eval_path(cfg, job), "config", "eval", k) for k in ("runs", "seed"))
        if not (isinstance(runs, int) and isinstance(seed, int)):
            return None
        sets += episode_sets(runs, seed, method.classical)
    return sets


def paired_runs(cfg: StudyConfig, a: Method, b: Method, conds: tuple[str, ...] = ("static",)) -> bool:
    """Whether the per-run values of `a` and `b` (under each of `conds`) pair run by run: run k of each met the same
    episode sets, and the runs met different ones (so that run k matches run k and no other). A study evaluated
    before the pairing (every policy on one episode set, the controllers on others) is unpaired."""
    sets = [run_episode_sets(cfg, m, c) for m in (a, b) for c in conds]
    first = sets[0]
    return first is not None and len(set(first)) == len(first) >= 2 and all(x == first for x in sets)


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


def welch(a, b, paired: bool = False) -> float:
    """Two-sided p-value of Welch's t-test over the finite values (with `paired`, the paired t-test over the runs'
    differences); NaN (no verdict) with fewer than two on either side; 1.0 when neither side has spread and the means
    are equal, 0.0 when they differ."""
    return infer("difference", a, b, paired=paired).p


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
    return infer("equivalence", x, margin=margin).p


def exceeds(x, margin: float) -> float:
    """One-sided p-value that the mean of `x` lies beyond +-`margin` on the side of its sign (below ALPHA: the
    runs show the change to be larger than the margin); NaN with fewer than two finite runs."""
    return infer("beyond", x, margin=margin).p


KINDS = {
    "difference": "difference, two-sided",
    "equivalence": "TOST within +-{m}",
    "beyond": "one-sided, beyond +-{m}",
    "noninferiority": "non-inferiority, > -{m}",
    "inferiority": "inferiority, < -{m}",
}
"""The tests, each a t-test on an estimate d (a mean, a difference of means, or the mean of paired differences) with
standard error se and df degrees of freedom; m is the margin:
    difference      H1: d != 0                p = 2 P(T > |d| / se)
    equivalence     H1: -m < d < m (TOST)      p = max(P(T > (d + m) / se), P(T < (d - m) / se))
    beyond          H1: |d| > m, on d's side   p = P(T > (|d| - m) / se)
    noninferiority  H1: d > -m                 p = P(T > (d + m) / se)
    inferiority     H1: d < -m                 p = P(T < (d + m) / se)"""
POWER_TARGET = 0.8
MAX_RUNS = 1000
"""The largest number of runs (per sample) searched for POWER_TARGET."""
QUAD_POINTS = 200
"""Equal-probability points of the standard error's distribution that a TOST's power averages over."""


@dataclasses.dataclass(frozen=True)
class Spread:
    """The design of an estimate: the std (ddof 1) and size of each sample: one (one sample, or the per-run
    differences of paired runs) or two (two independent samples, Welch-Satterthwaite)."""

    sd: tuple[float, ...]
    n: tuple[int, ...]

    def se_df(self, n=None):
        """Standard error and degrees of freedom at the observed sizes, or with `n` (a number or an array) runs in
        every sample."""
        ns = [float(k) for k in self.n] if n is None else [np.asarray(n, dtype=np.float64)] * len(self.sd)
        v = [s**2 / k for s, k in zip(self.sd, ns)]
        se = np.sqrt(sum(v))
        if len(v) == 1:
            return se, ns[0] - 1
        return se, sum(v) ** 2 / sum(vi**2 / (k - 1) for vi, k in zip(v, ns))


@dataclasses.dataclass(frozen=True)
class Inference:
    """One test's result: its kind (KINDS), estimate, margin (NaN for a difference test), design and p-value."""

    kind: str
    estimate: float
    margin: float
    spread: Spread
    p: float
    paired: bool = False

    @property
    def design(self) -> str:
        return "paired" if self.paired else "Welch" if len(self.spread.sd) == 2 else "one sample"

    @property
    def runs(self) -> str:
        """The runs it used: '5 pairs', '5 vs 5' or '5'."""
        n = self.spread.n
        return "-" if not n else f"{n[0]} pairs" if self.paired else " vs ".join(str(k) for k in n)

    @property
    def testable(self) -> bool:
        """A p-value, and some spread (without any, the verdict is certain and a power means nothing)."""
        return not math.isnan(self.p) and any(not np.isclose(s, 0.0) for s in self.spread.sd)

    @property
    def reachable(self) -> bool:
        """Whether the test passes with enough runs if the true estimate were the observed one (not for a
        difference of zero, or an estimate on the wrong side of its margin)."""
        return in_h1(self.kind, self.estimate, self.margin, same=self.estimate == 0.0)

    def power(self, n=None):
        """Power at ALPHA if the true estimate and stds were the observed ones (NaN where not `testable`), at the
        observed runs or with `n` per sample: the chance that the test passes, from the noncentral t of its statistic
        (Welch's df for two samples). The TOST passes when d_hat lies within +-(m - t_crit se_hat): that chance under
        a normal d_hat, averaged over se_hat's (scaled chi) distribution at QUAD_POINTS quantiles."""
        if not self.testable:
            return math.nan
        from scipy import stats  # noqa: PLC0415 (defers scipy: only a report needs it)

        se, df = self.spread.se_df(n)
        d, m = self.estimate, self.margin
        if self.kind == "difference":
            tc = stats.t.ppf(1 - ALPHA / 2, df)
            return stats.nct.sf(tc, df, d / se) + stats.nct.sf(tc, df, -d / se)  # P(T > tc) + P(T < -tc)
        tc = stats.t.ppf(1 - ALPHA, df)
        if self.kind == "equivalence":  # d_hat within +-(m - tc se_hat), averaged over se_hat's distribution
            df, se, tc = (np.asarray(x, dtype=np.float64)[..., None] for x in (df, se, tc))
            q = (np.arange(QUAD_POINTS) + 0.5) / QUAD_POINTS
            half = m - tc * se * np.sqrt(stats.chi2.ppf(q, df) / df)
            inside = stats.norm.cdf((half - d) / se) - stats.norm.cdf((-half - d) / se)
            return np.where(half > 0, inside, 0.0).mean(axis=-1)[()]
        ncp = {"beyond": abs(d) - m, "noninferiority": d + m, "inferiority": -(d + m)}[self.kind] / se
        return stats.nct.sf(tc, df, ncp)

    def runs_for_power(self, target: float = POWER_TARGET) -> int | None:
        """The fewest runs per sample (2 to MAX_RUNS; pairs when paired) with `power` >= `target` at the observed
        estimate and stds; None where not `testable` or `reachable`, or not reached by MAX_RUNS."""
        if not (self.testable and self.reachable):
            return None
        n = np.arange(2, MAX_RUNS + 1)
        ok = np.nonzero(np.asarray(self.power(n)) >= target)[0]
        return int(n[ok[0]]) if ok.size else None

    def runs_text(self) -> str:
        """`runs_for_power` as text: 'n/a' where the test cannot reach it, '>1000' where MAX_RUNS are not enough."""
        n = self.runs_for_power()
        return str(n) if n is not None else f">{MAX_RUNS}" if self.testable and self.reachable else "n/a"

    def describe(self) -> str:
        """'TOST within +-1.85, paired'."""
        return KINDS[self.kind].format(m=f"{self.margin:.3g}") + f", {self.design}"


def in_h1(kind: str, d: float, m: float, same: bool) -> bool:
    """Whether an estimate `d` lies in test `kind`'s alternative (KINDS) with margin `m`; `same`: it is no difference."""
    return {"difference": not same, "equivalence": abs(d) < m, "beyond": abs(d) > m, "noninferiority": d > -m,
            "inferiority": d < -m}[kind]


def infer(kind: str, a, b=None, margin: float = math.nan, paired: bool = False) -> Inference:
    """The test `kind` (KINDS) of the mean of `a` (`b` None), of mean(a) - mean(b) (two samples, Welch), or with
    `paired` of the mean of a - b run by run (a run non-finite on either side dropped). Non-finite runs are dropped;
    fewer than two left on a side: p NaN. Without spread the verdict is certain: p 0.0 where the estimate lies in
    H1, else 1.0."""
    from scipy import stats  # noqa: PLC0415 (defers scipy: only a report needs it)

    a = np.asarray(a, dtype=np.float64).ravel()
    if b is None:
        samples = [finite(a)]
    elif paired:
        b = np.asarray(b, dtype=np.float64).ravel()
        if a.shape != b.shape:
            raise ValueError(f"paired runs need as many on each side, got {a.size} and {b.size}")
        keep = np.isfinite(a) & np.isfinite(b)
        samples = [a[keep] - b[keep]]
    else:
        samples = [finite(a), finite(b)]
    if min(x.size for x in samples) < 2:
        return Inference(kind, math.nan, margin, Spread((), ()), math.nan, paired)
    spread = Spread(tuple(float(x.std(ddof=1)) for x in samples), tuple(int(x.size) for x in samples))
    d = float(samples[0].mean() - (samples[1].mean() if len(samples) == 2 else 0.0))
    m = margin
    if all(np.isclose(s, 0.0) for s in spread.sd):
        same = np.isclose(samples[0].mean(), samples[1].mean()) if len(samples) == 2 else np.isclose(d, 0.0)
        return Inference(kind, d, m, spread, 0.0 if in_h1(kind, d, m, same) else 1.0, paired)
    se, df = spread.se_df()
    t = stats.t
    p = {"difference": lambda: 2 * t.sf(abs(d) / se, df),
         "equivalence": lambda: max(t.sf((d + m) / se, df), t.cdf((d - m) / se, df)),
         "beyond": lambda: t.sf((abs(d) - m) / se, df),
         "noninferiority": lambda: t.sf((d + m) / se, df),
         "inferiority": lambda: t.cdf((d + m) / se, df)}[kind]()
    return Inference(kind, d, m, spread, float(p), paired)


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
