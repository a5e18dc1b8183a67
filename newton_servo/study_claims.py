"""The paper's claims (end of SPEC 8), each checked in a finished study by a stated rule over runs.

Rules (ALPHA = 0.05, runs as in `study_stats`):
    comparable      Welch's t-test finds no difference (p >= ALPHA): 'not shown different', low power at 5 runs
    better / less   a difference in that direction with Welch p < ALPHA
    barely matters  every change is shown to lie within a margin: two one-sided t-tests (TOST), p < ALPHA
"""

from __future__ import annotations

import pathlib

import numpy as np

from newton_servo.runio import read_curves
from newton_servo.study import CURRICULA, StudyConfig, run_name
from newton_servo.study_stats import ALPHA, delta, delta_pct, fmean, pct, run_values, tost, verdict, welch

NAMES = {"direct": "Direct PPO", "visual": "Visual PPO", "dynamics": "Dynamics PPO", "joint": "Joint PPO",
         "direct:no_depth": "Direct PPO (No Depth)", "classical2d": "Classical 2D", "classical3d": "Classical 3D"}
LEARNED, CLASSICAL = ("direct", "visual"), ("classical2d", "classical3d")
INTRINSICS_METHODS = ("direct", "direct:no_depth", "visual", "classical2d", "classical3d")
INTRINSICS_MARGIN = (1.2, 0.018)
"""The paper's bound on |dR| [%] and |dSuccess| under a focal-length change, used as the TOST margin."""
DROPOUT_MARGIN_PCT = 2.0
"""'Little effect' of dropout: |dR| within this [%] (the paper's largest dropout change is 1.75%)."""
TRACKING = (("center_error", "centre error", 4), ("depth_error", "depth error", 3), ("success", "success", 3),
            ("episode_length", "episode length", 1))
CONVERGED_CHANGE_PCT = 1.0
"""A seed counts as converged when its training reward changes by less than this [%] from the second-last to the
last tenth of its iterations."""


def claims(cfg: StudyConfig) -> list[tuple[str, str, str]]:
    """(claim, verdict, evidence) for each of the paper's claims."""
    v = lambda a, m, cond="static": run_values(cfg, a, cond, m)  # noqa: E731
    out = []
    r = {c: v(c, "reward") for c in CURRICULA}
    ps = {c: welch(r[c], r["direct"]) for c in CURRICULA[1:]}
    differ = [f"{NAMES[c]} {label} {fmean(v(c, m)):.{d}f} vs Direct {fmean(v('direct', m)):.{d}f} (p = {p:.3g})"
              for c in CURRICULA[1:] for m, label, d in TRACKING if (p := welch(v(c, m), v("direct", m))) < ALPHA]
    out.append(("Comparable nominal results across curricula (static reward), with complementary advantages across "
                "tracking metrics", verdict(all(p >= ALPHA for p in ps.values()), *ps.values()),
                "reward " + "; ".join(f"{NAMES[c]} {fmean(r[c]):.2f} vs Direct {fmean(r['direct']):.2f} (p = {p:.3f})"
                                      for c, p in ps.items())
                + ". Tracking metrics that differ from Direct's: " + ("; ".join(differ) or "none")))
    full_s, np_s = v("direct:full", "survival"), v("direct:no_proprio", "survival")
    p = welch(full_s, np_s)
    out.append(("Proprioception is needed for survival", verdict(fmean(np_s) < fmean(full_s) and p < ALPHA, p),
                f"survival Full {100 * fmean(full_s):.1f}% vs No Proprioception {100 * fmean(np_s):.1f}% (p = {p:.3g})"))
    full_c, so_c = v("direct:full", "center_error"), v("direct:state_only", "center_error")
    p = welch(full_c, so_c)
    out.append(("Image cues are needed for centring", verdict(fmean(so_c) > fmean(full_c) and p < ALPHA, p),
                f"centre error Full {fmean(full_c):.4f} vs State Only {fmean(so_c):.4f} (p = {p:.3g})"))
    full_r, nd_r = v("direct:full", "reward"), v("direct:no_depth", "reward")
    p = welch(full_r, nd_r)
    out.append(("Depth is not needed in this range (No Depth comparable to or better than Full, static reward)",
                verdict(fmean(nd_r) >= fmean(full_r) or p >= ALPHA, p),
                f"reward No Depth {fmean(nd_r):.2f} vs Full {fmean(full_r):.2f} (p = {p:.3g})"))
    out.append(_classical_best(cfg))
    for cond, label in (("helix", "helix motion"), ("visual", "visual noise"), ("action", "action noise")):
        out.append(_degrades_less(cfg, cond, label))
    out.append(_survives_visual_noise(cfg))
    out.append(_dropout(cfg))
    out.append(_intrinsics(cfg))
    return out


def _classical_best(cfg: StudyConfig) -> tuple[str, str, str]:
    v = lambda a, m: run_values(cfg, a, "static", m)  # noqa: E731
    best = max(LEARNED, key=lambda a: fmean(v(a, "reward")))
    cbest = max(CLASSICAL, key=lambda a: fmean(v(a, "reward")))
    p = welch(v(cbest, "reward"), v(best, "reward"))
    others = "; ".join(f"{label} {fmean(v(cbest, m)):.{d}f} vs {fmean(v(best, m)):.{d}f} (p = {welch(v(cbest, m), v(best, m)):.3g})"
                       for m, label, d in TRACKING[:3])
    return ("Classical is best nominally (static reward)",
            verdict(fmean(v(cbest, "reward")) > fmean(v(best, "reward")) and p < ALPHA, p),
            f"reward {NAMES[cbest]} {fmean(v(cbest, 'reward')):.2f} vs best learned ({NAMES[best]}) "
            f"{fmean(v(best, 'reward')):.2f} (p = {p:.3g}); the same pair on {others}")


def _degrades_less(cfg: StudyConfig, cond: str, label: str) -> tuple[str, str, str]:
    """Learned vs classical reward change under `cond`: the least robust learned against the most robust classical."""
    d = {a: delta_pct(cfg, a, cond) for a in LEARNED + CLASSICAL}
    worst_learned = min(LEARNED, key=lambda a: fmean(d[a]))
    best_classical = max(CLASSICAL, key=lambda a: fmean(d[a]))
    p = welch(d[worst_learned], d[best_classical])
    holds = fmean(d[worst_learned]) > fmean(d[best_classical]) and p < ALPHA
    return (f"Learned policies degrade less than classical under {label} (dR)", verdict(holds, p),
            "dR " + ", ".join(f"{NAMES[a]} {fmean(x):+.2f}%" for a, x in d.items())
            + f"; least robust learned vs most robust classical p = {p:.3g}")


def _survives_visual_noise(cfg: StudyConfig) -> tuple[str, str, str]:
    s = {a: run_values(cfg, a, "visual", "survival") for a in LEARNED + CLASSICAL}
    worst_learned = min(LEARNED, key=lambda a: fmean(s[a]))
    best_classical = max(CLASSICAL, key=lambda a: fmean(s[a]))
    p = welch(s[worst_learned], s[best_classical])
    holds = fmean(s[worst_learned]) > fmean(s[best_classical]) and p < ALPHA
    return ("Learned policies survive visual noise better than classical (paper: above 97% vs about 85-87%)",
            verdict(holds, p),
            "survival " + ", ".join(f"{NAMES[a]} {100 * fmean(x):.1f}% (runs {_runs_pct(x)})" for a, x in s.items())
            + f"; least surviving learned vs most surviving classical p = {p:.3g}")


def _dropout(cfg: StudyConfig) -> tuple[str, str, str]:
    d = {a: delta_pct(cfg, a, "dropout") for a in LEARNED + CLASSICAL}
    ps = {a: tost(x, DROPOUT_MARGIN_PCT) for a, x in d.items()}
    return (f"Dropout has little effect across methods (|dR| within {DROPOUT_MARGIN_PCT:g}%, TOST)",
            verdict(all(p < ALPHA for p in ps.values()), *ps.values()),
            "dR " + ", ".join(f"{NAMES[a]} {fmean(x):+.2f}% (p = {ps[a]:.3g})" for a, x in d.items()))


def _intrinsics(cfg: StudyConfig) -> tuple[str, str, str]:
    """Every method's dR and dSuccess at both focal scales shown within the paper's bounds by TOST."""
    mr, msucc = INTRINSICS_MARGIN
    cells, fails = [], []
    for a in INTRINSICS_METHODS:
        for f in ("focal0.8", "focal1.2"):
            dr, ds = delta_pct(cfg, a, f), delta(cfg, a, f, "success")
            pr, psu = tost(dr, mr), tost(ds, msucc)
            cells += [pr, psu]
            if not (pr < ALPHA and psu < ALPHA):
                fails.append(f"{NAMES[a]} x{f[5:]}: dR {fmean(dr):+.2f}% (p = {pr:.2g}), dSuccess {fmean(ds):+.4f} "
                             f"(p = {psu:.2g})")
    worst = {a: max(abs(fmean(delta_pct(cfg, a, f))) for f in ("focal0.8", "focal1.2")) for a in INTRINSICS_METHODS}
    return (f"Camera intrinsics barely matter (paper: |dR| <= {mr:g}% and |dSuccess| <= {msucc:g} for every method; "
            "TOST with those margins)", verdict(not fails, *cells),
            "largest |dR| over both scales: " + ", ".join(f"{NAMES[a]} {w:.2f}%" for a, w in worst.items())
            + ". Not shown within the bounds: " + ("; ".join(fails) or "none"))


def _runs_pct(x) -> str:
    return ", ".join(f"{100 * y:.0f}" for y in np.asarray(x, dtype=np.float64))


def convergence(cfg: StudyConfig) -> str:
    """Whether Direct PPO's training reward had stopped rising by the end of the budget, seed by seed."""
    changes = []
    for s in range(cfg.seeds):
        rows = read_curves(pathlib.Path(cfg.out) / "runs" / run_name("direct", "full", s))
        r = np.array([row.get("Episode_Reward/total", np.nan) for row in rows], dtype=np.float64)
        k = len(r) // 10
        before = np.nanmean(r[-2 * k:-k]) if k >= 1 else np.nan
        changes.append(100.0 * (np.nanmean(r[-k:]) - before) / abs(before) if k >= 1 and before else np.nan)
    c = np.array(changes)
    if not np.isfinite(c).any():
        return "not measured (too few training iterations recorded)"
    per_seed = ", ".join(f"seed {s} {x:+.2f}%" for s, x in enumerate(c))
    rising = [s for s, x in enumerate(c) if x >= CONVERGED_CHANGE_PCT]
    falling = [s for s, x in enumerate(c) if x <= -CONVERGED_CHANGE_PCT]
    if not rising and not falling:
        state = f"converged by this measure (every seed within {CONVERGED_CHANGE_PCT:g}%)"
    elif rising:
        state = (f"not converged: seed{'s' * (len(rising) > 1)} {', '.join(map(str, rising))} still rising by "
                 f"{CONVERGED_CHANGE_PCT:g}% or more, so this budget is below Direct PPO's convergence for "
                 f"{len(rising)} of {len(c)} seeds")
    else:
        state = f"no seed still rising, but seed{'s' * (len(falling) > 1)} {', '.join(map(str, falling))} falling"
    return (f"Direct PPO's training reward changed by {pct(c)} from the second-last to the last tenth of its "
            f"iterations ({per_seed}): {state}")
