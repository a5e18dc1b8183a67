"""Tables (Markdown + CSV), the training-curve figure and REPORT.md of a finished study (SPEC 7, 8)."""

from __future__ import annotations

import io
import math
import pathlib
import platform
import time

import numpy as np

from newton_servo.config import GPU_NUM_ENVS, OBS_DIMS
from newton_servo.runio import atomic_write_bytes, atomic_write_text, read_curves, short_revision
from newton_servo.study.claims import (
    EQUIVALENCE_MARGIN_PCT,
    INTRINSICS_METHODS,
    LEARNED,
    ClaimTest,
    check_claims,
    convergence,
)
from newton_servo.study.compare import changes_section
from newton_servo.study.jobs import (
    ABLATION_METHODS,
    CLASSICAL,
    CLASSICAL_2D,
    CLASSICAL_3D,
    FOCAL_CONDITIONS,
    LEARNED_METHODS,
    OBS_TITLES,
    Method,
    StudyConfig,
    run_dir,
)
from newton_servo.study.record import environments, eval_commits, machines, parts_table, run_commits, wall_clock
from newton_servo.study.stats import (
    ALPHA,
    MAX_RUNS,
    POWER_TARGET,
    delta,
    delta_pct,
    md_cell,
    md_table,
    ms,
    pct,
    percent,
    run_values,
    signed,
    table,
)

COLUMNS = {
    "table1_curricula": ["method", "reward", "episode length", "centre error", "depth error [m]", "success",
                         "survival [%]"],
    "table2_ablation": ["observation", "dim", "reward", "centre error", "depth error [m]", "success", "survival [%]"],
    "table3_motion": ["method", "static R", "lateral R", "helix R", "dR_H [%]", "helix success", "helix survival [%]"],
    "table4_robustness": ["method", "dR action noise 0.2 [%]", "dR visual noise 0.2 [%]", "dR dropout 0.2 [%]",
                          "survival under visual noise [%]"],
    "table5_intrinsics": ["method", "dR f x0.8 [%]", "dSuccess f x0.8", "dR f x1.2 [%]", "dSuccess f x1.2"],
}
PAPER = {  # SPEC 8 and the paper's tables, in our columns; for side-by-side comparison only
    "table1_curricula": [
        ["Direct PPO", "96.01 +- 1.89", "495.9 +- 4.7", "0.0233 +- 0.0077", "1.3925 +- 0.6671", "0.2825 +- 0.2046", "-"],
        ["Visual PPO", "95.94 +- 1.41", "496.4 +- 4.9", "0.0388 +- 0.0329", "1.1669 +- 0.2578", "0.3835 +- 0.1306", "-"],
        ["Dynamics PPO", "96.56 +- 2.07", "498.2 +- 1.6", "0.0257 +- 0.0113", "1.4297 +- 0.2884", "0.3257 +- 0.1054", "-"],
        ["Joint PPO", "96.35 +- 2.78", "496.9 +- 2.8", "0.0515 +- 0.0539", "1.7296 +- 0.5923", "0.2877 +- 0.2242", "-"]],
    "table2_ablation": [
        ["Full", "12", "89.09 +- 3.22", "0.0230", "0.9779", "0.4719", "97.1"],
        ["No Depth", "11", "94.17 +- 3.72", "0.0182", "0.7986", "0.5318", "98.7"],
        ["No Proprioception", "3", "2.87 +- 1.09", "0.2649", "0.8022", "0.3674", "4.4"],
        ["State Only", "9", "58.01 +- 4.30", "0.2649", "0.8494", "0.3131", "100.0"]],
    "table3_motion": [
        ["Direct PPO", "89.37", "87.86", "82.60", "-7.58", "0.4050", "97.3"],
        ["Visual PPO", "87.41", "88.60", "83.97", "-3.94", "0.4216", "97.7"],
        ["Classical 2D", "99.37", "97.29", "87.74", "-11.71", "0.5248", "94.6"],
        ["Classical 3D", "102.12", "99.77", "85.97", "-15.82", "0.6818", "84.9"]],
    "table4_robustness": [
        ["Direct PPO", "+2.08", "-27.09", "+1.75", "97.3"], ["Visual PPO", "+0.01", "-25.43", "+0.40", "97.2"],
        ["Classical 2D", "-9.08", "-36.62", "+0.46", "86.7"], ["Classical 3D", "-6.16", "-39.05", "-0.16", "85.1"]],
    "table5_intrinsics": [
        ["Direct PPO", "+0.4", "+0.018", "-0.7", "-0.002"], ["Direct PPO (No Depth)", "-1.2", "+0.009", "+0.3", "-0.005"],
        ["Classical 2D", "-0.4", "+0.000", "+0.6", "+0.001"], ["Classical 3D", "-0.8", "-0.006", "+0.5", "-0.001"]],
}
PAPER_NOTE = {
    "table1_curricula": "the paper gives no survival here",
    "table2_ablation": "the paper gives a std for the reward only",
    "table3_motion": "the paper's dR_H divides the mean rewards",
    "table4_robustness": "no std given",
    "table5_intrinsics": "no std given; the paper has no Visual PPO row here",
}
METRICS_NOTE = (
    "Metrics (SPEC 4): reward is the episode's sum of weighted terms x dt (a perfect 10 s episode scores 100); episode "
    "length in policy steps (500 = the 10 s limit); centre error sqrt(u^2 + v^2) in normalised image coordinates and "
    "depth error |depth - d*| in m, both over visible steps; success is the fraction of steps with the target visible, "
    "centre error < 0.05 and depth error < 0.5 m; survival is the share of episodes that reach the time limit. A "
    "change dR is the mean over runs of each run's 100 (R - R_static) / |R_static|, paired by seed; its std is in "
    "percentage points. dSuccess is the same difference of success, unscaled.")


def _static_row(cfg: StudyConfig, name: str, method: Method) -> list:
    v = lambda m: run_values(cfg, method, "static", m)  # noqa: E731
    return [name, ms(v("reward"), 2), ms(v("episode_length"), 1), ms(v("center_error"), 4), ms(v("depth_error"), 4),
            ms(v("success"), 4), percent(v("survival"))]


def build_tables(cfg: StudyConfig) -> dict[str, tuple[str, str]]:
    rows = [_static_row(cfg, m.title, m) for m in LEARNED_METHODS]
    rows += [_static_row(cfg, "Reference: Classical 2D (centring only)", CLASSICAL_2D),
             _static_row(cfg, "Reference: Classical 3D", CLASSICAL_3D)]
    t = {"table1_curricula": table(COLUMNS["table1_curricula"], rows)}
    rows = []
    for m in ABLATION_METHODS:
        name = OBS_TITLES[m.obs]
        row = _static_row(cfg, name, m)
        rows.append([name, str(OBS_DIMS[m.obs]), *row[1:2], *row[3:]])
    t["table2_ablation"] = table(COLUMNS["table2_ablation"], rows)
    rows = []
    for a in LEARNED + CLASSICAL:
        r = lambda cond, a=a: run_values(cfg, a, cond, "reward")  # noqa: E731
        rows.append([a.title, ms(r("static"), 2), ms(r("lateral"), 2), ms(r("helix"), 2), pct(delta_pct(cfg, a, "helix")),
                     ms(run_values(cfg, a, "helix", "success"), 4), percent(run_values(cfg, a, "helix", "survival"))])
    t["table3_motion"] = table(COLUMNS["table3_motion"], rows)
    rows = []
    for a in LEARNED + CLASSICAL:
        rows.append([a.title, pct(delta_pct(cfg, a, "action")), pct(delta_pct(cfg, a, "visual")),
                     pct(delta_pct(cfg, a, "dropout")), percent(run_values(cfg, a, "visual", "survival"))])
    t["table4_robustness"] = table(COLUMNS["table4_robustness"], rows)
    rows = []
    for a in INTRINSICS_METHODS:
        row = [a.title]
        for f in FOCAL_CONDITIONS:
            row += [pct(delta_pct(cfg, a, f)), signed(delta(cfg, a, f, "success"), 4)]
        rows.append(row)
    t["table5_intrinsics"] = table(COLUMNS["table5_intrinsics"], rows)
    return t


def per_seed_table(cfg: StudyConfig) -> str:
    """Each learned method's static reward / success / survival seed by seed, so that an outlier seed (which a
    mean +- std hides) can be seen."""
    agents = [(m.title, m) for m in LEARNED_METHODS] + [(OBS_TITLES[m.obs] + " (Direct)", m) for m in ABLATION_METHODS[1:]]
    rows = []
    for name, a in agents:
        vals = [run_values(cfg, a, "static", m) for m in ("reward", "success", "survival")]
        rows.append([name] + [f"{r:.1f} / {s:.2f} / {100 * v:.0f}%" for r, s, v in zip(*vals)])
    return md_table(["method"] + [f"seed {s}" for s in range(cfg.seeds)], rows)


def plot_curves(cfg: StudyConfig, path: pathlib.Path) -> None:
    import matplotlib  # noqa: PLC0415 (defers matplotlib: only a finished study draws)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415 (after choosing the headless backend)

    panels = [("Episode_Reward/total", "(a) episodic reward"), ("Metrics/episode_length", "(b) episode length"),
              ("Metrics/success", "(c) successful-step rate"), ("Metrics/center_error", "(d) centre error")]
    fig, axes = plt.subplots(1, 4, figsize=(18, 4))
    counts = set()
    for c in LEARNED_METHODS:
        runs = [read_curves(run_dir(cfg, c.run(s))) for s in range(cfg.seeds)]
        runs = [r for r in runs if r]
        counts.add(len(runs))
        if not runs:
            continue
        n = min(len(r) for r in runs)
        x = np.array([row["env_steps"] for row in runs[0][:n]]) / 1e6
        for ax, (key, title) in zip(axes, panels):
            y = np.array([[row[key] for row in r[:n]] for r in runs])
            m, sd = y.mean(axis=0), y.std(axis=0, ddof=1) if len(runs) > 1 else np.zeros(n)
            ax.plot(x, m, label=c.title)
            ax.fill_between(x, m - sd, m + sd, alpha=0.2)
            ax.set_title(title)
            ax.set_xlabel("env-steps [M]")
    axes[0].legend()
    seeds = f"{max(counts)}" if len(counts) == 1 else f"{min(counts)}-{max(counts)}"
    fig.suptitle(f"Equal-budget training, mean and one std over {seeds} seeds (each curriculum on its own task)")
    save_figure(fig, path)


def save_figure(fig, path: pathlib.Path) -> None:
    """Lay out `fig`, write it as a PNG (atomically) and close it."""
    import matplotlib.pyplot as plt  # noqa: PLC0415 (defers matplotlib)

    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def write_outputs(cfg: StudyConfig, timing: dict) -> dict:
    out = pathlib.Path(cfg.out)
    tables = build_tables(cfg)
    for name, (md, csv_text) in tables.items():
        atomic_write_text(out / f"{name}.md", md + "\n")
        atomic_write_text(out / f"{name}.csv", csv_text)
    plot_curves(cfg, out / "training_curves.png")
    verdicts, tests = check_claims(cfg)
    atomic_write_text(out / "REPORT.md", report_text(cfg, tables, verdicts, timing, tests))
    return {"tables": list(tables), "claims": verdicts}


def _section(title: str, name: str, tables: dict) -> list[str]:
    return [f"## {title}", "", tables[name][0], "", f"Paper ({PAPER_NOTE[name]}):", "",
            md_table(COLUMNS[name], PAPER[name]), ""]


TESTS_NOTE = (
    "Every test behind the claims above, at alpha = {alpha}: two methods' runs paired by episode set where run k of "
    "each met the same initial conditions (a t-test on the per-run differences), else two samples (Welch); a change "
    "dR or dSuccess is one sample (already paired by seed). Estimate: the first method's mean minus the second's (or "
    "the mean change). Power: the chance the test passes at alpha if the true estimate and stds were the observed "
    "ones, with the runs it had; for a difference test this follows from p itself (p = alpha gives about 50 %), so "
    "read the last column: the runs per method (pairs, where paired) that {target:.0f} % power would need at the "
    "observed estimate and stds, searched up to {max_runs}. 'n/a' where the test cannot pass at the observed "
    "estimate however many runs (a difference of zero, an equivalence estimate outside its margin, a 'beyond' one "
    "inside it) or there is no spread; '>{max_runs}' where {max_runs} are not enough.")


def claim_tests_table(tests: list[ClaimTest]) -> str:
    """One row per test: its claim (on the first of its rows), comparison, test, runs, estimate, p, power and the
    runs POWER_TARGET needs."""
    rows, last = [], None
    for t in tests:
        r = t.result
        power = r.power()
        rows.append([t.claim if t.claim != last else "", t.comparison, r.describe(), r.runs,
                     _text(r.estimate, "{:+.4g}"), _text(r.p, "{:.3g}"), _text(100 * power, "{:.0f} %"),
                     r.runs_text()])
        last = t.claim
    return md_table(["claim", "comparison", "test", "runs", "estimate", "p", "power",
                     f"runs for {100 * POWER_TARGET:.0f} % power"], rows)


def _text(x: float, fmt: str) -> str:
    return "n/a" if math.isnan(x) else fmt.format(x)


def report_text(cfg: StudyConfig, tables: dict, verdicts, timing: dict, tests: list[ClaimTest] | None = None) -> str:
    train_env, eval_env, shared = environments(cfg)
    lines = [
        "# Reproduction of 'Learning to Fly' on newton-servo",
        "",
        f"Generated {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by `scripts/reproduce.py` at commit "
        f"{short_revision()}. Training runs made at commit {run_commits(cfg)}; evaluations made at commit "
        f"{eval_commits(cfg)}.",
        "",
        f"- Machine: {machines(timing)}; this report made with Python {platform.python_version()}.",
        f"- Budget: {cfg.budget_env_steps:,} env-steps per training run ({cfg.num_envs:,} environments"
        + (f"; SPEC 5's PPO uses {GPU_NUM_ENVS:,}" if cfg.num_envs != GPU_NUM_ENVS else "")
        + f"), the same for every curriculum and variant; {cfg.seeds} seeds; {cfg.episodes} episodes per evaluation run.",
        f"- Physics: training {train_env}; evaluation {eval_env}, "
        + ("the same environment for every method" if shared else
           "**not the same environment for every evaluation**: compare across methods with care")
        + ("." if train_env == eval_env else
           "; the policies are evaluated in other physics than they were trained in."),
        f"- Wall-clock: {wall_clock(timing)}; the parts are listed at the end.",
        "- Convergence (SPEC 5 asks for the smallest budget at which Direct PPO converges; this study ran one "
        "budget): " + convergence(cfg) + ".",
        "- Statistics: mean +- std over runs (learned: training seeds; classical: evaluation seeds; run k of every "
        "method meets the same episode set k where the study was evaluated so). Each claim is 'holds' (the runs show "
        "it), 'contradicted' (they show the opposite) or 'not shown' (neither), at alpha = "
        f"{ALPHA}, with margins fixed before the data: 'comparable' means two one-sided t-tests (TOST) show each "
        f"curriculum's static reward within {EQUIVALENCE_MARGIN_PCT:g} % of Direct's mean (contradicted where a "
        "one-sided t-test shows one beyond); 'not needed' means a one-sided non-inferiority test shows No Depth not "
        f"worse than Full by more than {EQUIVALENCE_MARGIN_PCT:g} % (contradicted where it shows it worse by more); "
        "'better' / 'less' means a two-sided t-test finds a difference in that direction (contradicted by one the "
        "other way); 'barely matters' / 'little effect' means TOST shows the change within the stated margin "
        "(contradicted where a one-sided t-test shows it beyond). Two methods' runs are compared pairwise where they "
        "met the same episode sets, else by Welch's two-sample t-test. With "
        f"{cfg.seeds} runs per method the tests have little power; the last section lists every test with its "
        "power and the runs 80 % power would need.",
        "- " + METRICS_NOTE,
        "- The paper's numbers (SPEC 8) are shown under each table for comparison, not as targets: its own tables "
        "disagree with each other in places.",
        "",
    ]
    lines += _section("1. Equal-budget curriculum comparison (hard static, p = 1)", "table1_curricula", tables)
    lines += ["![training curves](training_curves.png)", "",
              "The curves are of each run's own training task: the Visual, Dynamics and Joint curricula ramp from "
              "easier tasks to the final one over the first 60% of the budget, so their early curves are not "
              "comparable with Direct's; the table above evaluates every policy on the same hard static task.", ""]
    lines += _section("2. Observation ablation (Direct PPO, hard static)", "table2_ablation", tables)
    lines += _section("3. Zero-shot target motion", "table3_motion", tables)
    lines += _section("4. Robustness at level 0.2", "table4_robustness", tables)
    lines += _section("5. Camera intrinsics (focal length x0.8, x1.2)", "table5_intrinsics", tables)
    lines += ["## The paper's claims, checked in our runs", "", "| claim | verdict | numbers |", "|---|---|---|"]
    lines += [f"| {md_cell(c)} | {md_cell(v)} | {md_cell(e)} |" for c, v, e in verdicts]
    lines += ["", *changes_section(cfg.out, verdicts)]
    lines += ["## Per-seed static results (reward / success / survival)", "",
              f"A mean +- std over {cfg.seeds} seeds hides a seed that failed to learn; here is each one.", "",
              per_seed_table(cfg), ""]
    if tests is not None:
        lines += ["## Every test behind the claims", "",
                  TESTS_NOTE.format(alpha=ALPHA, target=100 * POWER_TARGET, max_runs=MAX_RUNS), "",
                  claim_tests_table(tests), ""]
    lines += ["## Parts of the study", "", parts_table(timing), ""]
    return "\n".join(lines)
