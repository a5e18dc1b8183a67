"""Tables (Markdown + CSV), the training-curve figure and REPORT.md of a finished study (SPEC 7, 8)."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import pathlib
import platform
import time

import numpy as np

from newton_servo.evaluate import with_runs_kept
from newton_servo.runio import atomic_write_bytes, atomic_write_text, read_curves, short_revision
from newton_servo.study import ABLATIONS, BESIDE_TRAINING, CURRICULA, StudyConfig, card_name, eval_path, run_name

NAMES = {"direct": "Direct PPO", "visual": "Visual PPO", "dynamics": "Dynamics PPO", "joint": "Joint PPO",
         "classical2d": "Classical 2D", "classical3d": "Classical 3D"}
ABL_NAMES = {"full": ("Full", 12), "no_depth": ("No Depth", 11), "no_proprio": ("No Proprioception", 3),
             "state_only": ("State Only", 9)}
PAPER = {  # SPEC 8, for side-by-side comparison only
    "curricula": {"Direct PPO": "96.01 / 495.9 / 0.0233 / 1.3925 / 0.2825", "Visual PPO": "95.94 / 496.4 / 0.0388 / 1.1669 / 0.3835",
                  "Dynamics PPO": "96.56 / 498.2 / 0.0257 / 1.4297 / 0.3257", "Joint PPO": "96.35 / 496.9 / 0.0515 / 1.7296 / 0.2877"},
    "ablation": {"Full": "89.09 / 0.0230 / 0.9779 / 0.4719 / 97.1%", "No Depth": "94.17 / 0.0182 / 0.7986 / 0.5318 / 98.7%",
                 "No Proprioception": "2.87 / 0.2649 / 0.8022 / 0.3674 / 4.4%", "State Only": "58.01 / 0.2649 / 0.8494 / 0.3131 / 100.0%"},
    "motion": {"Direct PPO": "89.37 / 87.86 / 82.60 / -7.58% / 0.4050 / 97.3%", "Visual PPO": "87.41 / 88.60 / 83.97 / -3.94% / 0.4216 / 97.7%",
               "Classical 2D": "99.37 / 97.29 / 87.74 / -11.71% / 0.5248 / 94.6%", "Classical 3D": "102.12 / 99.77 / 85.97 / -15.82% / 0.6818 / 84.9%"},
    "robustness": {"Direct PPO": "+2.08% / -27.09% / +1.75% / 97.3%", "Visual PPO": "+0.01% / -25.43% / +0.40% / 97.2%",
                   "Classical 2D": "-9.08% / -36.62% / +0.46% / 86.7%", "Classical 3D": "-6.16% / -39.05% / -0.16% / 85.1%"},
    "intrinsics": "|dR| <= 1.2% and |dSuccess| <= 0.018 for every method",
}
ALPHA = 0.05
LOOSE_INTRINSICS = (5.0, 0.05)
"""Looser bounds on the largest |dR| [%] and |dSuccess| under a focal-length change, for 'holds loosely'."""


def run_values(cfg: StudyConfig, agent: str, cond: str, metric: str) -> np.ndarray:
    """Per-run values: a learned method's seeds (one evaluation each), a controller's evaluation seeds."""
    if agent in ("classical2d", "classical3d"):
        data = json.loads(eval_path(cfg, agent, cond).read_text())
        return np.array(data["metrics"][metric]["runs"], dtype=np.float64)
    curriculum, obs = agent.split(":") if ":" in agent else (agent, "full")
    vals = []
    for s in range(cfg.seeds):
        data = json.loads(eval_path(cfg, run_name(curriculum, obs, s), cond).read_text())
        vals.append(data["metrics"][metric]["mean"])
    return np.array(vals, dtype=np.float64)


@dataclasses.dataclass(frozen=True)
class Stat:
    """Mean and std over runs (non-finite values dropped), as Markdown text ('90.59 +- 3.48') and as two numeric
    CSV columns."""

    mean: float
    std: float
    digits: int
    fmt: str = "{m:.{d}f} +- {s:.{d}f}"
    dropped: int = 0  # runs left out as non-finite (a metric no step of theirs defined)
    total: int = 0

    @classmethod
    def of(cls, x: np.ndarray, digits: int, fmt: str = "{m:.{d}f} +- {s:.{d}f}") -> Stat:
        x = np.asarray(x, dtype=np.float64).ravel()
        total = x.size
        x = x[np.isfinite(x)]
        if x.size == 0:
            return cls(float("nan"), float("nan"), digits, fmt, total, total)
        return cls(float(x.mean()), float(x.std(ddof=1)) if x.size > 1 else 0.0, digits, fmt, total - x.size, total)

    def __str__(self) -> str:
        if self.mean != self.mean:
            return "n/a"
        return with_runs_kept(self.fmt.format(m=self.mean, s=self.std, d=self.digits), self.total - self.dropped,
                              self.total)


def ms(x: np.ndarray, digits: int) -> Stat:
    return Stat.of(x, digits)


def survival_pct(x: np.ndarray) -> Stat:
    """A survival fraction as percent."""
    return Stat.of(100 * np.asarray(x, dtype=np.float64), 1, "{m:.{d}f} +- {s:.{d}f} %")


def pct(x: np.ndarray) -> Stat:
    """A relative change [%] with its sign."""
    return Stat.of(x, 2, "{m:+.{d}f}% +- {s:.{d}f}")


def signed(x: np.ndarray, digits: int) -> Stat:
    return Stat.of(x, digits, "{m:+.{d}f} +- {s:.{d}f}")


def delta_pct(cfg, agent, cond, base="static", metric="reward") -> np.ndarray:
    """Per-run relative change of `metric` from `base` to `cond` [%], paired by seed."""
    a, b = run_values(cfg, agent, cond, metric), run_values(cfg, agent, base, metric)
    return 100.0 * (a - b) / np.abs(b)


def welch(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided p-value of Welch's t-test over the finite values; NaN (no verdict) with fewer than two on
    either side; 1.0 when neither side has spread and the means are equal, 0.0 when they differ."""
    from scipy import stats  # noqa: PLC0415

    a, b = (np.asarray(x, dtype=np.float64) for x in (a, b))
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size < 2 or b.size < 2:
        return float("nan")
    if np.allclose(a.std(), 0) and np.allclose(b.std(), 0):
        return 1.0 if np.isclose(a.mean(), b.mean()) else 0.0
    return float(stats.ttest_ind(a, b, equal_var=False).pvalue)


def md_cell(value) -> str:
    """A Markdown table cell: '|' inside it escaped, so that it stays one cell."""
    return str(value).replace("|", "\\|")


def table(header: list[str], rows: list[list]) -> tuple[str, str]:
    """Markdown and CSV of one table; a Stat cell is one Markdown cell but two CSV columns (mean, std)."""
    md = ["| " + " | ".join(md_cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    md += ["| " + " | ".join(md_cell(c) for c in r) + " |" for r in rows]
    csv_header = []
    for i, h in enumerate(header):
        csv_header += [f"{h} mean", f"{h} std"] if rows and isinstance(rows[0][i], Stat) else [h]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(csv_header)
    for r in rows:
        w.writerow([x for c in r for x in ((_num(c.mean), _num(c.std)) if isinstance(c, Stat) else (c,))])
    return "\n".join(md), buf.getvalue()


def _num(x: float) -> str:
    return "" if x != x else repr(float(x))


def build_tables(cfg: StudyConfig) -> dict[str, tuple[str, str]]:
    t = {}
    rows = []
    for c in CURRICULA:
        v = lambda m, c=c: run_values(cfg, c, "static", m)  # noqa: E731
        rows.append([NAMES[c], ms(v("reward"), 2), ms(v("episode_length"), 1), ms(v("center_error"), 4),
                     ms(v("depth_error"), 4), ms(v("success"), 4), ms(v("survival"), 3)])
    v = lambda m: run_values(cfg, "classical2d", "static", m)  # noqa: E731
    rows.append(["Centring-only reference (Classical 2D)", ms(v("reward"), 2), ms(v("episode_length"), 1),
                 ms(v("center_error"), 4), ms(v("depth_error"), 4), ms(v("success"), 4), ms(v("survival"), 3)])
    t["table1_curricula"] = table(["method", "reward", "episode length", "centre error", "depth error [m]", "success",
                                   "survival"], rows)
    rows = []
    for o in ABLATIONS:
        name, dim = ABL_NAMES[o]
        v = lambda m, o=o: run_values(cfg, f"direct:{o}", "static", m)  # noqa: E731
        rows.append([name, str(dim), ms(v("reward"), 2), ms(v("center_error"), 4), ms(v("depth_error"), 4),
                     ms(v("success"), 4), survival_pct(v("survival"))])
    t["table2_ablation"] = table(["observation", "dim", "reward", "centre error", "depth error [m]", "success",
                                  "survival"], rows)
    rows = []
    for a in ("direct", "visual", "classical2d", "classical3d"):
        r = lambda cond, a=a: run_values(cfg, a, cond, "reward")  # noqa: E731
        rows.append([NAMES[a], ms(r("static"), 2), ms(r("lateral"), 2), ms(r("helix"), 2), pct(delta_pct(cfg, a, "helix")),
                     ms(run_values(cfg, a, "helix", "success"), 4), survival_pct(run_values(cfg, a, "helix", "survival"))])
    t["table3_motion"] = table(["method", "static R", "lateral R", "helix R", "dR_H", "helix success",
                                "helix survival"], rows)
    rows = []
    for a in ("direct", "visual", "classical2d", "classical3d"):
        rows.append([NAMES[a], pct(delta_pct(cfg, a, "action")), pct(delta_pct(cfg, a, "visual")),
                     pct(delta_pct(cfg, a, "dropout")), survival_pct(run_values(cfg, a, "visual", "survival"))])
    t["table4_robustness"] = table(["method (dR vs clean)", "action noise 0.2", "visual noise 0.2", "dropout 0.2",
                                    "survival under visual noise"], rows)
    rows = []
    for a in ("direct", "visual", "classical2d", "classical3d"):
        row = [NAMES[a]]
        for f in ("focal0.8", "focal1.2"):
            ds = run_values(cfg, a, f, "success") - run_values(cfg, a, "static", "success")
            row += [pct(delta_pct(cfg, a, f)), signed(ds, 4)]
        rows.append(row)
    t["table5_intrinsics"] = table(["method", "dR (f x0.8)", "dSuccess (f x0.8)", "dR (f x1.2)", "dSuccess (f x1.2)"],
                                   rows)
    return t


def plot_curves(cfg: StudyConfig, path: pathlib.Path) -> None:
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    panels = [("Episode_Reward/total", "(a) episodic reward"), ("Metrics/episode_length", "(b) episode length"),
              ("Metrics/success", "(c) successful-step rate"), ("Metrics/center_error", "(d) centre error")]
    fig, axes = plt.subplots(1, 4, figsize=(18, 4))
    for c in CURRICULA:
        runs = [read_curves(pathlib.Path(cfg.out) / "runs" / run_name(c, "full", s)) for s in range(cfg.seeds)]
        runs = [r for r in runs if r]
        if not runs:
            continue
        n = min(len(r) for r in runs)
        x = np.array([row["env_steps"] for row in runs[0][:n]]) / 1e6
        for ax, (key, title) in zip(axes, panels):
            y = np.array([[row[key] for row in r[:n]] for r in runs])
            m, sd = y.mean(axis=0), y.std(axis=0, ddof=1) if len(runs) > 1 else np.zeros(n)
            ax.plot(x, m, label=NAMES[c])
            ax.fill_between(x, m - sd, m + sd, alpha=0.2)
            ax.set_title(title)
            ax.set_xlabel("env-steps [M]")
    axes[0].legend()
    fig.suptitle(f"Equal-budget training, mean and one std over {cfg.seeds} seeds")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


CONVERGED_CHANGE_PCT = 1.0
"""Direct PPO counts as converged when its training reward changes by less than this [%] from the second-last to
the last tenth of the iterations (mean over seeds)."""


def convergence(cfg: StudyConfig) -> str:
    """Whether Direct PPO's training reward had stopped rising by the end of the budget, from its curves."""
    changes = []
    for s in range(cfg.seeds):
        rows = read_curves(pathlib.Path(cfg.out) / "runs" / run_name("direct", "full", s))
        r = np.array([row.get("Episode_Reward/total", np.nan) for row in rows], dtype=np.float64)
        k = len(r) // 10
        if k >= 1:
            last, before = np.nanmean(r[-k:]), np.nanmean(r[-2 * k:-k])
            changes.append(100.0 * (last - before) / abs(before) if before else np.nan)
    change = pct(np.array(changes))
    if change.mean != change.mean:
        return "not measured (too few training iterations recorded)"
    if abs(change.mean) < CONVERGED_CHANGE_PCT:
        state = f"converged by this measure (less than {CONVERGED_CHANGE_PCT:g}%)"
    elif change.mean > 0:
        state = "still rising: this budget is below Direct PPO's convergence, and the results are of under-trained policies"
    else:
        state = "falling at the end of training"
    return (f"Direct PPO's training reward changed by {change} (over {len(changes)} seeds) from the second-last to the "
            f"last tenth of its iterations: {state}")


def verdict(holds: bool, *p_values: float) -> str:
    """'holds' / 'does not hold', or 'inconclusive' where a test had too few finite runs (p is NaN)."""
    if any(p != p for p in p_values):
        return "inconclusive (fewer than 2 finite runs)"
    return "holds" if holds else "does not hold"


def claims(cfg: StudyConfig) -> list[tuple[str, str, str]]:
    """(claim, verdict, evidence) for each of the paper's claims, by Welch's t-test at alpha = 0.05."""
    out = []
    r = {c: run_values(cfg, c, "static", "reward") for c in CURRICULA}
    ps = {c: welch(r[c], r["direct"]) for c in CURRICULA[1:]}
    comparable = all(p >= ALPHA for p in ps.values())
    out.append(("Comparable nominal results across curricula",
                verdict(comparable, *ps.values()),
                "; ".join(f"{NAMES[c]} {r[c].mean():.2f} vs Direct {r['direct'].mean():.2f} (p = {p:.3f})"
                          for c, p in ps.items())))
    full_s = run_values(cfg, "direct:full", "static", "survival")
    np_s = run_values(cfg, "direct:no_proprio", "static", "survival")
    p = welch(full_s, np_s)
    out.append(("Proprioception is needed for survival",
                verdict(np_s.mean() < full_s.mean() and p < ALPHA, p),
                f"survival Full {100 * full_s.mean():.1f}% vs No Proprioception {100 * np_s.mean():.1f}% (p = {p:.3g})"))
    full_c = run_values(cfg, "direct:full", "static", "center_error")
    so_c = run_values(cfg, "direct:state_only", "static", "center_error")
    p = welch(full_c, so_c)
    out.append(("Image cues are needed for centring",
                verdict(so_c.mean() > full_c.mean() and p < ALPHA, p),
                f"centre error Full {full_c.mean():.4f} vs State Only {so_c.mean():.4f} (p = {p:.3g})"))
    full_r = run_values(cfg, "direct:full", "static", "reward")
    nd_r = run_values(cfg, "direct:no_depth", "static", "reward")
    p = welch(full_r, nd_r)
    out.append(("Depth is not needed in this range (No Depth comparable to or better than Full)",
                verdict(nd_r.mean() >= full_r.mean() or p >= ALPHA, p),
                f"reward No Depth {nd_r.mean():.2f} vs Full {full_r.mean():.2f} (p = {p:.3g})"))
    best = max(("direct", "visual"), key=lambda a: run_values(cfg, a, "static", "reward").mean())
    c3, lb = run_values(cfg, "classical3d", "static", "reward"), run_values(cfg, best, "static", "reward")
    c2 = run_values(cfg, "classical2d", "static", "reward")
    cbest, cname = (c3, "Classical 3D") if c3.mean() >= c2.mean() else (c2, "Classical 2D")
    p = welch(cbest, lb)
    out.append(("Classical is best nominally",
                verdict(cbest.mean() > lb.mean() and p < ALPHA, p),
                f"static reward {cname} {cbest.mean():.2f} vs best learned ({NAMES[best]}) {lb.mean():.2f} (p = {p:.3g})"))
    for cond, label in (("helix", "helix motion"), ("visual", "visual noise"), ("action", "action noise")):
        learned = {a: delta_pct(cfg, a, cond) for a in ("direct", "visual")}
        classical = {a: delta_pct(cfg, a, cond) for a in ("classical2d", "classical3d")}
        worst_learned = min(learned, key=lambda a: learned[a].mean())
        best_classical = max(classical, key=lambda a: classical[a].mean())
        p = welch(learned[worst_learned], classical[best_classical])
        holds = learned[worst_learned].mean() > classical[best_classical].mean() and p < ALPHA
        out.append((f"Learned policies degrade less than classical under {label}",
                    verdict(holds, p),
                    "dR " + ", ".join(f"{NAMES[a]} {v.mean():+.2f}%" for a, v in {**learned, **classical}.items())
                    + f"; least robust learned vs most robust classical p = {p:.3g}"))
    worst_r, worst_s = 0.0, 0.0
    for a in ("direct", "visual", "classical2d", "classical3d"):
        for f in ("focal0.8", "focal1.2"):
            worst_r = max(worst_r, abs(delta_pct(cfg, a, f).mean()))
            ds = run_values(cfg, a, f, "success") - run_values(cfg, a, "static", "success")
            worst_s = max(worst_s, abs(ds.mean()))
    strict = worst_r <= 1.2 and worst_s <= 0.018
    loose = worst_r <= LOOSE_INTRINSICS[0] and worst_s <= LOOSE_INTRINSICS[1]
    out.append(("Camera intrinsics barely matter (paper: |dR| <= 1.2%, |dSuccess| <= 0.018; loosely: "
                f"|dR| <= {LOOSE_INTRINSICS[0]:g}%, |dSuccess| <= {LOOSE_INTRINSICS[1]:g})",
                "holds" if strict else ("holds loosely" if loose else "does not hold"),
                f"largest |dR| {worst_r:.2f}%, largest |dSuccess| {worst_s:.4f} over both scales and all four methods"))
    return out


def write_outputs(cfg: StudyConfig, timing: dict) -> dict:
    out = pathlib.Path(cfg.out)
    tables = build_tables(cfg)
    for name, (md, csv_text) in tables.items():
        atomic_write_text(out / f"{name}.md", md + "\n")
        atomic_write_text(out / f"{name}.csv", csv_text)
    plot_curves(cfg, out / "training_curves.png")
    verdicts = claims(cfg)
    atomic_write_text(out / "REPORT.md", report_text(cfg, tables, verdicts, timing))
    return {"tables": list(tables), "claims": verdicts}


def _machine(cfg: StudyConfig) -> str:
    if cfg.device.startswith("cuda"):
        return f"GPU {card_name(cfg.device)}"
    from newton_servo.bench import machine_name  # noqa: PLC0415

    return f"CPU {machine_name('cpu')}"


def _parts(timing: dict) -> str:
    """Each call's share of the study, as 'training 12 runs in 4.1 min on cuda:0 (card, 8 at once, date)'."""
    def where(p: dict) -> str:
        card = p.get("card", p["device"])
        return f"{p['device']}" + (f", {card}" if card != p["device"] else "")

    def when(p: dict) -> str:
        return p["date"] + (f", at {p['commit']}" if p.get("commit") else "")

    parts = [f"training {p['runs']} runs in {p['wall_s'] / 60:.1f} min on {where(p)}"
             f"{', %d at once' % p['jobs'] if p.get('jobs', 1) > 1 else ''} ({when(p)})"
             for p in timing.get("train_parts", [])]
    parts += [f"evaluation{' of %d' % p['evals'] if 'evals' in p else ''}"
              f"{' (%s)' % p['what'] if p.get('what') else ''} in {p['wall_s'] / 60:.1f} min on "
              f"{where(p)} ({when(p)})" for p in timing.get("eval_parts", [])]
    return "; ".join(parts) or "none recorded"


def report_text(cfg: StudyConfig, tables: dict, verdicts, timing: dict) -> str:
    parts = timing.get("train_parts", []) + timing.get("eval_parts", [])
    made_at = sorted({p["commit"] for p in parts if p.get("commit")})
    if made_at and any(not p.get("commit") for p in parts):
        made_at.append("an unrecorded commit (older parts)")
    train_s = sum(p["wall_s"] for p in timing.get("train_parts", []))
    eval_s = sum(p["wall_s"] for p in timing.get("eval_parts", []))
    overlap_s = sum(p["wall_s"] for p in timing.get("eval_parts", []) if p.get("what") == BESIDE_TRAINING)
    lines = [
        "# Reproduction of 'Learning to Fly' on newton-servo",
        "",
        f"Generated {time.strftime('%Y-%m-%d %H:%M')} by `scripts/reproduce.py` at commit {short_revision()}"
        + (f"; the runs and evaluations were made at commit {', '.join(made_at)}." if made_at else "."),
        "",
        f"- Machine: {_machine(cfg)}, Python {platform.python_version()}; device `{cfg.device}`.",
        f"- Budget: {cfg.budget_env_steps:,} env-steps per training run ({cfg.num_envs} environments), the same for "
        f"every curriculum and variant; {cfg.seeds} seeds; {cfg.episodes} episodes per evaluation run.",
        f"- Wall-clock: training {train_s / 60:.1f} min, evaluation {eval_s / 60:.1f} min"
        f"{' (%.1f min of it alongside the training)' % (overlap_s / 60) if overlap_s else ''}, "
        f"{(train_s + eval_s - overlap_s) / 60:.1f} min in all. Parts: " + _parts(timing) + ".",
        "- Convergence (SPEC 5 asks for the smallest budget at which Direct PPO converges): " + convergence(cfg) + ".",
        "- Statistics: mean +- std over runs (learned: training seeds; classical: evaluation seeds). 'Comparable' "
        f"means Welch's t-test over runs finds no difference at alpha = {ALPHA}; 'better' / 'less' means a difference "
        f"in that direction with p < {ALPHA}. With {cfg.seeds} runs per method the test has little power: read "
        "'comparable' as 'not shown different'.",
        "- The paper's numbers (SPEC 8) are shown for comparison, not as targets: its own tables disagree with each "
        "other in places.",
        "",
        "## 1. Equal-budget curriculum comparison (hard static, p = 1)",
        "", tables["table1_curricula"][0], "",
        "Paper (reward / ep. length / centre err / depth err / success): " + "; ".join(
            f"{k}: {v}" for k, v in PAPER["curricula"].items()),
        "", "![training curves](training_curves.png)", "",
        "## 2. Observation ablation (Direct PPO, hard static)",
        "", tables["table2_ablation"][0], "",
        "Paper (reward / centre / depth / success / survival): " + "; ".join(f"{k}: {v}" for k, v in PAPER["ablation"].items()),
        "",
        "## 3. Zero-shot target motion",
        "", tables["table3_motion"][0], "",
        "Paper (static / lateral / helix R / dR_H / helix success / helix survival): " + "; ".join(
            f"{k}: {v}" for k, v in PAPER["motion"].items()),
        "",
        "## 4. Robustness at level 0.2",
        "", tables["table4_robustness"][0], "",
        "Paper (action / visual / dropout / survival under visual noise): " + "; ".join(
            f"{k}: {v}" for k, v in PAPER["robustness"].items()),
        "",
        "## 5. Camera intrinsics (focal length x0.8, x1.2)",
        "", tables["table5_intrinsics"][0], "",
        f"Paper: {PAPER['intrinsics']}.",
        "",
        "## The paper's claims, checked in our runs",
        "",
        "| claim | verdict | numbers |",
        "|---|---|---|",
    ]
    lines += [f"| {md_cell(c)} | {md_cell(v)} | {md_cell(e)} |" for c, v, e in verdicts]
    lines.append("")
    return "\n".join(lines)

