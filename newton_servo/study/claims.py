"""The paper's claims (end of SPEC 8), each checked in a finished study by a stated rule over runs.

Rules (ALPHA = 0.05, runs as in `study.stats`); each verdict is 'holds', 'contradicted' (the runs show the
opposite) or 'not shown' (neither). Two methods' runs are compared pairwise where run k of each met episode set k
(`stats.paired_runs`: a paired t-test on the per-run differences), else as two samples (Welch); margins are fixed
here, before the data:
    comparable      every curriculum's mean static reward is shown within +-EQUIVALENCE_MARGIN_PCT % of Direct's mean
                    of Direct's by TOST (p < ALPHA); contradicted where one is shown beyond it (one-sided, p < ALPHA)
    not needed      No Depth's reward is shown not worse than Full's by more than EQUIVALENCE_MARGIN_PCT % of Full's
                    mean (non-inferiority, one-sided p < ALPHA); contradicted where it is shown worse by more
    better / less   a difference in that direction (two-sided p < ALPHA); contradicted by one the other way
    barely matters  every change is shown within a margin by TOST (p < ALPHA); contradicted where one is shown
                    beyond it (one-sided, p < ALPHA)
Every test is also kept as a `ClaimTest`, with its power at the observed estimate and spread and the runs that 80 %
power would need (`stats.Inference`): the report lists them all.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from newton_servo.runio import read_curves
from newton_servo.study.jobs import (
    CLASSICAL,
    CONDITIONS,
    DIRECT,
    FOCAL_CONDITIONS,
    FOCAL_METHODS,
    LEARNED_METHODS,
    SHIFT_METHODS,
    VISUAL,
    Method,
    StudyConfig,
    run_dir,
)
from newton_servo.study.stats import (
    ALPHA,
    Inference,
    delta,
    delta_pct,
    fmean,
    infer,
    paired_runs,
    pct,
    run_values,
    verdict,
)

LEARNED = SHIFT_METHODS
"""The learned methods compared with the classical controllers (Direct and Visual PPO)."""
INTRINSICS_METHODS = (DIRECT, *FOCAL_METHODS, VISUAL, *CLASSICAL)
INTRINSICS_MARGIN = (1.2, 0.018)
"""The paper's bound on |dR| [%] and |dSuccess| under a focal-length change, used as the TOST margin."""
DROPOUT_MARGIN_PCT = 2.0
"""'Little effect' of dropout: |dR| within this [%] (the paper's largest dropout change is 1.75%)."""
EQUIVALENCE_MARGIN_PCT = 2.0
"""'Comparable' static rewards: within this [%] of the reference's mean (Direct's; Full's, the same runs, for No
Depth's non-inferiority). The paper's curricula lie within 0.7 % of each other (95.94-96.56); 2 % is the bound of
'little effect' used for dropout too."""
TRACKING = (("center_error", "centre error", 4), ("depth_error", "depth error", 3), ("success", "success", 3),
            ("episode_length", "episode length", 1))
CONVERGED_CHANGE_PCT = 1.0
"""A seed counts as converged when its training reward changes by less than this [%] from the second-last to the
last tenth of its iterations."""
Claim = tuple[str, str, str]
"""(claim, verdict, evidence)."""


@dataclasses.dataclass(frozen=True)
class ClaimTest:
    """One test behind a claim: what it compares, and its result."""

    claim: str
    comparison: str
    result: Inference


def _test(tests: list | None, claim: str, comparison: str, kind: str, a, b=None, margin: float = math.nan,
          paired: bool = False) -> Inference:
    """`stats.infer`, kept in `tests` (when given) under `claim`."""
    r = infer(kind, a, b, margin, paired)
    if tests is not None:
        tests.append(ClaimTest(claim, comparison, r))
    return r


def _how(paired: bool) -> str:
    return "paired by episode set" if paired else "unpaired"


def _above(claim: str, a, b, paired: bool, tests: list | None, comparison: str) -> tuple[str, float]:
    """(verdict, p) of the claim that the runs `a` lie above the runs `b` (a two-sided difference test)."""
    p = _test(tests, claim, comparison, "difference", a, b, paired=paired).p
    sig = p < ALPHA
    return verdict(fmean(a) > fmean(b) and sig, fmean(a) < fmean(b) and sig, p), p


def _pair(claim: str, a, b, what: str, paired: bool = False, tests: list | None = None,
          comparison: str = "") -> Claim:
    """Claim that `a` is larger than `b` (their runs), with `what` describing the numbers."""
    v, p = _above(claim, a, b, paired, tests, comparison or what)
    return claim, v, f"{what} (p = {p:.3g}, {_how(paired)})"


def claims(cfg: StudyConfig) -> list[Claim]:
    """(claim, verdict, evidence) for each of the paper's claims."""
    return check_claims(cfg)[0]


def check_claims(cfg: StudyConfig) -> tuple[list[Claim], list[ClaimTest]]:
    """Each of the paper's claims, and every test behind them."""
    v = lambda a, m, cond="static": run_values(cfg, a, cond, m)  # noqa: E731
    tests: list[ClaimTest] = []
    out = [_comparable(cfg, tests)]
    no_proprio, state_only, no_depth = (Method("direct", o) for o in ("no_proprio", "state_only", "no_depth"))
    full_s, np_s = v(DIRECT, "survival"), v(no_proprio, "survival")
    out.append(_pair("Proprioception is needed for survival", full_s, np_s,
                     f"survival Full {100 * fmean(full_s):.1f}% vs No Proprioception {100 * fmean(np_s):.1f}%",
                     paired_runs(cfg, DIRECT, no_proprio), tests, "Full vs No Proprioception, static survival"))
    full_c, so_c = v(DIRECT, "center_error"), v(state_only, "center_error")
    out.append(_pair("Image cues are needed for centring (centre error)", so_c, full_c,
                     f"centre error State Only {fmean(so_c):.4f} vs Full {fmean(full_c):.4f}",
                     paired_runs(cfg, DIRECT, state_only), tests, "State Only vs Full, static centre error"))
    out.append(_depth(cfg, tests, v(DIRECT, "reward"), v(no_depth, "reward"), paired_runs(cfg, DIRECT, no_depth)))
    out.append(_classical_best(cfg, tests))
    for cond, label in (("helix", "helix motion"), ("visual", "visual noise"), ("action", "action noise")):
        out.append(_learned_vs_classical(cfg, f"Learned policies degrade less than classical under {label} (dR)",
                                         {a: delta_pct(cfg, a, cond) for a in LEARNED + CLASSICAL}, "dR", "%+.2f%%",
                                         (cond, "static"), tests))
    out.append(_learned_vs_classical(
        cfg, "Learned policies survive visual noise better than classical (paper: above 97% vs about 85-87%)",
        {a: 100 * run_values(cfg, a, "visual", "survival") for a in LEARNED + CLASSICAL}, "survival", "%.1f%%",
        ("visual",), tests))
    out.append(_dropout(cfg, tests))
    out.append(_intrinsics(cfg, tests))
    return out, tests


def _comparable(cfg: StudyConfig, tests: list) -> Claim:
    """Every other curriculum's static reward within the margin of Direct's (TOST); tracking differences listed."""
    claim = "Comparable nominal results across curricula (static reward)"
    others = LEARNED_METHODS[1:]  # the three curricula besides Direct
    r = {c: run_values(cfg, c, "static", "reward") for c in LEARNED_METHODS}
    margin = EQUIVALENCE_MARGIN_PCT / 100 * abs(fmean(r[DIRECT]))
    paired = {c: paired_runs(cfg, c, DIRECT) for c in others}
    within, beyond, parts = [], [], []
    for c in others:
        w = _test(tests, claim, f"{c.title} vs Direct PPO, static reward", "equivalence", r[c], r[DIRECT], margin,
                  paired[c])
        b = _test(tests, claim, f"{c.title} vs Direct PPO, static reward", "beyond", r[c], r[DIRECT], margin,
                  paired[c])
        within.append(w.p)
        beyond.append(b.p)
        parts.append(f"{c.title} {fmean(r[c]):.2f} vs Direct {fmean(r[DIRECT]):.2f} (within: p = {w.p:.2g}; beyond: "
                     f"p = {b.p:.2g}; {_how(paired[c])})")
    differ = []
    for c in others:
        for m, label, d in TRACKING:
            x, y = run_values(cfg, c, "static", m), run_values(cfg, DIRECT, "static", m)
            t = _test(tests, claim, f"{c.title} vs Direct PPO, static {label}", "difference", x, y, paired=paired[c])
            if t.p < ALPHA:
                differ.append(f"{c.title} {label} {fmean(x):.{d}f} vs Direct {fmean(y):.{d}f} (p = {t.p:.3g})")
    return (claim, verdict(all(p < ALPHA for p in within), any(p < ALPHA for p in beyond), *within, *beyond),
            f"reward within +-{margin:.2f} ({EQUIVALENCE_MARGIN_PCT:g}% of Direct's mean) by TOST: " + "; ".join(parts)
            + f". Tracking metrics that differ from Direct's ({len(TRACKING) * len(others)} tests, uncorrected): "
            + ("; ".join(differ) or "none"))


def _depth(cfg: StudyConfig, tests: list, full_r, nd_r, paired: bool) -> Claim:
    """No Depth not worse than Full by more than the margin (non-inferiority); contradicted where shown worse."""
    claim = "Depth is not needed in this range (No Depth not worse than Full by the margin, static reward)"
    margin = EQUIVALENCE_MARGIN_PCT / 100 * abs(fmean(full_r))
    what = "No Depth vs Full, static reward"
    ok = _test(tests, claim, what, "noninferiority", nd_r, full_r, margin, paired)
    worse = _test(tests, claim, what, "inferiority", nd_r, full_r, margin, paired)
    evidence = (f"reward No Depth {fmean(nd_r):.2f} vs Full {fmean(full_r):.2f}, margin {margin:.2f} "
                f"({EQUIVALENCE_MARGIN_PCT:g}% of Full's mean): not worse by more (p = {ok.p:.3g}); worse by more "
                f"(p = {worse.p:.3g}); {_how(paired)}")
    return claim, verdict(ok.p < ALPHA, worse.p < ALPHA, ok.p, worse.p), evidence


def _classical_best(cfg: StudyConfig, tests: list) -> Claim:
    claim = "Classical is best nominally (static reward)"
    v = lambda a, m: run_values(cfg, a, "static", m)  # noqa: E731
    best = max(LEARNED, key=lambda a: fmean(v(a, "reward")))
    cbest = max(CLASSICAL, key=lambda a: fmean(v(a, "reward")))
    paired = paired_runs(cfg, cbest, best)
    pair = f"{cbest.title} vs {best.title}, static"
    p = {m: _test(tests, claim, f"{pair} {label}", "difference", v(cbest, m), v(best, m), paired=paired).p
         for m, label, _ in TRACKING[:3]}
    others = "; ".join(f"{label} {fmean(v(cbest, m)):.{d}f} vs {fmean(v(best, m)):.{d}f} (p = {p[m]:.3g})"
                       for m, label, d in TRACKING[:3])
    claim, verdict_, evidence = _pair(claim, v(cbest, "reward"), v(best, "reward"),
                                      f"reward {cbest.title} {fmean(v(cbest, 'reward')):.2f} vs best learned "
                                      f"({best.title}) {fmean(v(best, 'reward')):.2f}", paired, tests, f"{pair} reward")
    return claim, verdict_, f"{evidence}; the same pair on {others}"


def _learned_vs_classical(cfg: StudyConfig, claim: str, x: dict, label: str, fmt: str, conds: tuple[str, ...],
                          tests: list) -> Claim:
    """Learned above classical in `x` (per method, higher is better, made from `conds`): the weakest learned method
    against the strongest classical one."""
    worst_learned = min(LEARNED, key=lambda a: fmean(x[a]))
    best_classical = max(CLASSICAL, key=lambda a: fmean(x[a]))
    paired = paired_runs(cfg, worst_learned, best_classical, conds)
    v, p = _above(claim, x[worst_learned], x[best_classical], paired, tests,
                  f"{worst_learned.title} vs {best_classical.title}, {label} ({conds[0]})")
    return (claim, v, f"{label} " + ", ".join(f"{a.title} {fmt % fmean(y)}" + _runs(y, label) for a, y in x.items())
            + f"; weakest learned vs strongest classical (p = {p:.3g}, {_how(paired)})")


def _runs(y, label: str) -> str:
    return f" (runs {', '.join(f'{z:.0f}' for z in np.asarray(y, dtype=np.float64))})" if label == "survival" else ""


def _dropout(cfg: StudyConfig, tests: list) -> Claim:
    claim = f"Dropout has little effect across methods (|dR| within {DROPOUT_MARGIN_PCT:g}%)"
    d = {a: delta_pct(cfg, a, "dropout") for a in LEARNED + CLASSICAL}
    small = {a: _test(tests, claim, f"{a.title}, dR dropout", "equivalence", x, margin=DROPOUT_MARGIN_PCT).p
             for a, x in d.items()}
    large = {a: _test(tests, claim, f"{a.title}, dR dropout", "beyond", x, margin=DROPOUT_MARGIN_PCT).p
             for a, x in d.items()}
    return (claim, verdict(all(p < ALPHA for p in small.values()), any(p < ALPHA for p in large.values()),
                           *small.values(), *large.values()),
            "dR " + ", ".join(f"{a.title} {fmean(x):+.2f}% (within: p = {small[a]:.2g}; beyond: p = {large[a]:.2g})"
                              for a, x in d.items()))


def _intrinsics(cfg: StudyConfig, tests: list) -> Claim:
    """Every method's dR and dSuccess at both focal scales shown within the paper's bounds by TOST."""
    mr, msucc = INTRINSICS_MARGIN
    claim = f"Camera intrinsics barely matter (paper: |dR| <= {mr:g}% and |dSuccess| <= {msucc:g} for every method)"
    ps, beyond, unshown = [], [], []
    for a in INTRINSICS_METHODS:
        for f in FOCAL_CONDITIONS:
            for x, m, name, unit in ((delta_pct(cfg, a, f), mr, "dR", "%+.2f%%"),
                                     (delta(cfg, a, f, "success"), msucc, "dSuccess", "%+.4f")):
                cell = f"{a.title} x{CONDITIONS[f].focal_scale:g} {name}"
                within = _test(tests, claim, cell, "equivalence", x, margin=m).p
                over = _test(tests, claim, cell, "beyond", x, margin=m).p
                ps += [within, over]
                cell = f"{cell} {unit % fmean(x)}"
                if over < ALPHA:
                    beyond.append(f"{cell} (p = {over:.2g})")
                elif not within < ALPHA:
                    unshown.append(f"{cell} (within: p = {within:.2g})")
    worst = {a: max(abs(fmean(delta_pct(cfg, a, f))) for f in FOCAL_CONDITIONS) for a in INTRINSICS_METHODS}
    return (claim, verdict(not beyond and not unshown, bool(beyond), *ps),
            "largest |dR| over both scales: " + ", ".join(f"{a.title} {w:.2f}%" for a, w in worst.items())
            + ". Shown beyond the bounds: " + ("; ".join(beyond) or "none")
            + ". Neither shown within nor beyond: " + ("; ".join(unshown) or "none"))


def convergence(cfg: StudyConfig) -> str:
    """Whether Direct PPO's training reward had stopped rising by the end of the budget, seed by seed."""
    changes = []
    for s in range(cfg.seeds):
        rows = read_curves(run_dir(cfg, DIRECT.run(s)))
        r = np.array([row.get("Episode_Reward/total", np.nan) for row in rows], dtype=np.float64)
        k = len(r) // 10
        before = np.nanmean(r[-2 * k:-k]) if k >= 1 else np.nan
        changes.append(100.0 * (np.nanmean(r[-k:]) - before) / abs(before) if k >= 1 and before else np.nan)
    c = np.array(changes)
    if not np.isfinite(c).any():
        return "not measured (too few training iterations recorded)"
    per_seed = ", ".join(f"seed {s} " + (f"{x:+.2f}%" if np.isfinite(x) else "not measured") for s, x in enumerate(c))
    rising = [str(s) for s, x in enumerate(c) if x >= CONVERGED_CHANGE_PCT]
    falling = [str(s) for s, x in enumerate(c) if x <= -CONVERGED_CHANGE_PCT]
    measured = int(np.isfinite(c).sum())
    if not rising and not falling:
        state = f"every measured seed ({measured} of {len(c)}) within {CONVERGED_CHANGE_PCT:g}%: converged by this measure"
    else:
        state = "; ".join(([f"still rising by {CONVERGED_CHANGE_PCT:g}% or more: seed{'s' * (len(rising) > 1)} "
                            f"{', '.join(rising)}"] if rising else [])
                          + ([f"falling by {CONVERGED_CHANGE_PCT:g}% or more: seed{'s' * (len(falling) > 1)} "
                              f"{', '.join(falling)}"] if falling else []))
        state += " (so not every seed had settled at this budget; the measure compares two tenths of a noisy curve)"
    return (f"Direct PPO's training reward changed by {pct(c)} from the second-last to the last tenth of its "
            f"iterations ({per_seed}): {state}")
