"""The paper's claims (end of SPEC 8), each checked in a finished study by a stated rule over runs.

Rules (ALPHA = 0.05, runs as in `study.stats`); each verdict is 'holds', 'contradicted' (the runs show the
opposite) or 'not shown' (neither):
    comparable      Welch's t-test finds no difference (p >= ALPHA): 'not shown different', low power at 5 runs;
                    contradicted by a difference at p < ALPHA
    better / less   a difference in that direction with Welch p < ALPHA; contradicted by one the other way
    barely matters  every change is shown within a margin by two one-sided t-tests (TOST, p < ALPHA);
                    contradicted where one is shown beyond it (one-sided t-test, p < ALPHA)
"""

from __future__ import annotations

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
from newton_servo.study.stats import ALPHA, delta, delta_pct, exceeds, fmean, pct, run_values, tost, verdict, welch

LEARNED = SHIFT_METHODS
"""The learned methods compared with the classical controllers (Direct and Visual PPO)."""
INTRINSICS_METHODS = (DIRECT, *FOCAL_METHODS, VISUAL, *CLASSICAL)
INTRINSICS_MARGIN = (1.2, 0.018)
"""The paper's bound on |dR| [%] and |dSuccess| under a focal-length change, used as the TOST margin."""
DROPOUT_MARGIN_PCT = 2.0
"""'Little effect' of dropout: |dR| within this [%] (the paper's largest dropout change is 1.75%)."""
TRACKING = (("center_error", "centre error", 4), ("depth_error", "depth error", 3), ("success", "success", 3),
            ("episode_length", "episode length", 1))
CONVERGED_CHANGE_PCT = 1.0
"""A seed counts as converged when its training reward changes by less than this [%] from the second-last to the
last tenth of its iterations."""


def _above(a, b) -> tuple[str, float]:
    """(verdict, Welch p) of the claim that the runs `a` lie above the runs `b`."""
    p = welch(a, b)
    sig = p < ALPHA
    return verdict(fmean(a) > fmean(b) and sig, fmean(a) < fmean(b) and sig, p), p


def _pair(claim: str, a, b, what: str) -> tuple[str, str, str]:
    """Claim that `a` is larger than `b` (their runs), with `what` describing the numbers."""
    v, p = _above(a, b)
    return claim, v, f"{what} (p = {p:.3g})"


def claims(cfg: StudyConfig) -> list[tuple[str, str, str]]:
    """(claim, verdict, evidence) for each of the paper's claims."""
    v = lambda a, m, cond="static": run_values(cfg, a, cond, m)  # noqa: E731
    out = []
    others = LEARNED_METHODS[1:]  # the three curricula besides Direct
    r = {c: v(c, "reward") for c in LEARNED_METHODS}
    ps = {c: welch(r[c], r[DIRECT]) for c in others}
    differ = [f"{c.title} {label} {fmean(v(c, m)):.{d}f} vs Direct {fmean(v(DIRECT, m)):.{d}f} (p = {p:.3g})"
              for c in others for m, label, d in TRACKING if (p := welch(v(c, m), v(DIRECT, m))) < ALPHA]
    out.append(("Comparable nominal results across curricula (static reward)",
                verdict(all(p >= ALPHA for p in ps.values()), any(p < ALPHA for p in ps.values()), *ps.values()),
                "reward " + "; ".join(f"{c.title} {fmean(r[c]):.2f} vs Direct {fmean(r[DIRECT]):.2f} (p = {p:.3f})"
                                      for c, p in ps.items())
                + f". Tracking metrics that differ from Direct's ({len(TRACKING) * len(others)} tests, "
                "uncorrected): " + ("; ".join(differ) or "none")))
    full_s, np_s = v(DIRECT, "survival"), v(Method("direct", "no_proprio"), "survival")
    out.append(_pair("Proprioception is needed for survival", full_s, np_s,
                     f"survival Full {100 * fmean(full_s):.1f}% vs No Proprioception {100 * fmean(np_s):.1f}%"))
    full_c, so_c = v(DIRECT, "center_error"), v(Method("direct", "state_only"), "center_error")
    out.append(_pair("Image cues are needed for centring (centre error)", so_c, full_c,
                     f"centre error State Only {fmean(so_c):.4f} vs Full {fmean(full_c):.4f}"))
    full_r, nd_r = v(DIRECT, "reward"), v(Method("direct", "no_depth"), "reward")
    p = welch(full_r, nd_r)
    out.append(("Depth is not needed in this range (No Depth not shown worse than Full, static reward)",
                verdict(fmean(nd_r) >= fmean(full_r) or p >= ALPHA, fmean(nd_r) < fmean(full_r) and p < ALPHA, p),
                f"reward No Depth {fmean(nd_r):.2f} vs Full {fmean(full_r):.2f} (p = {p:.3g})"))
    out.append(_classical_best(cfg))
    for cond, label in (("helix", "helix motion"), ("visual", "visual noise"), ("action", "action noise")):
        out.append(_learned_vs_classical(cfg, f"Learned policies degrade less than classical under {label} (dR)",
                                         {a: delta_pct(cfg, a, cond) for a in LEARNED + CLASSICAL}, "dR", "%+.2f%%"))
    out.append(_learned_vs_classical(
        cfg, "Learned policies survive visual noise better than classical (paper: above 97% vs about 85-87%)",
        {a: 100 * run_values(cfg, a, "visual", "survival") for a in LEARNED + CLASSICAL}, "survival", "%.1f%%"))
    out.append(_dropout(cfg))
    out.append(_intrinsics(cfg))
    return out


def _classical_best(cfg: StudyConfig) -> tuple[str, str, str]:
    v = lambda a, m: run_values(cfg, a, "static", m)  # noqa: E731
    best = max(LEARNED, key=lambda a: fmean(v(a, "reward")))
    cbest = max(CLASSICAL, key=lambda a: fmean(v(a, "reward")))
    others = "; ".join(f"{label} {fmean(v(cbest, m)):.{d}f} vs {fmean(v(best, m)):.{d}f} (p = {welch(v(cbest, m), v(best, m)):.3g})"
                       for m, label, d in TRACKING[:3])
    claim, verdict_, evidence = _pair("Classical is best nominally (static reward)", v(cbest, "reward"), v(best, "reward"),
                                      f"reward {cbest.title} {fmean(v(cbest, 'reward')):.2f} vs best learned "
                                      f"({best.title}) {fmean(v(best, 'reward')):.2f}")
    return claim, verdict_, f"{evidence}; the same pair on {others}"


def _learned_vs_classical(cfg: StudyConfig, claim: str, x: dict, label: str, fmt: str) -> tuple[str, str, str]:
    """Learned above classical in `x` (per method, higher is better): the weakest learned method against the
    strongest classical one."""
    worst_learned = min(LEARNED, key=lambda a: fmean(x[a]))
    best_classical = max(CLASSICAL, key=lambda a: fmean(x[a]))
    v, p = _above(x[worst_learned], x[best_classical])
    return (claim, v, f"{label} " + ", ".join(f"{a.title} {fmt % fmean(y)}" + _runs(y, label) for a, y in x.items())
            + f"; weakest learned vs strongest classical (p = {p:.3g})")


def _runs(y, label: str) -> str:
    return f" (runs {', '.join(f'{z:.0f}' for z in np.asarray(y, dtype=np.float64))})" if label == "survival" else ""


def _dropout(cfg: StudyConfig) -> tuple[str, str, str]:
    d = {a: delta_pct(cfg, a, "dropout") for a in LEARNED + CLASSICAL}
    small = {a: tost(x, DROPOUT_MARGIN_PCT) for a, x in d.items()}
    large = {a: exceeds(x, DROPOUT_MARGIN_PCT) for a, x in d.items()}
    return (f"Dropout has little effect across methods (|dR| within {DROPOUT_MARGIN_PCT:g}%)",
            verdict(all(p < ALPHA for p in small.values()), any(p < ALPHA for p in large.values()),
                    *small.values(), *large.values()),
            "dR " + ", ".join(f"{a.title} {fmean(x):+.2f}% (within: p = {small[a]:.2g}; beyond: p = {large[a]:.2g})"
                              for a, x in d.items()))


def _intrinsics(cfg: StudyConfig) -> tuple[str, str, str]:
    """Every method's dR and dSuccess at both focal scales shown within the paper's bounds by TOST."""
    mr, msucc = INTRINSICS_MARGIN
    ps, beyond, unshown = [], [], []
    for a in INTRINSICS_METHODS:
        for f in FOCAL_CONDITIONS:
            for x, m, name, unit in ((delta_pct(cfg, a, f), mr, "dR", "%+.2f%%"),
                                     (delta(cfg, a, f, "success"), msucc, "dSuccess", "%+.4f")):
                within, over = tost(x, m), exceeds(x, m)
                ps += [within, over]
                cell = f"{a.title} x{CONDITIONS[f].focal_scale:g} {name} {unit % fmean(x)}"
                if over < ALPHA:
                    beyond.append(f"{cell} (p = {over:.2g})")
                elif not within < ALPHA:
                    unshown.append(f"{cell} (within: p = {within:.2g})")
    worst = {a: max(abs(fmean(delta_pct(cfg, a, f))) for f in FOCAL_CONDITIONS) for a in INTRINSICS_METHODS}
    return (f"Camera intrinsics barely matter (paper: |dR| <= {mr:g}% and |dSuccess| <= {msucc:g} for every method)",
            verdict(not beyond and not unshown, bool(beyond), *ps),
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
