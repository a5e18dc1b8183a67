"""The outputs of the differentiable-simulation comparison (`newton_servo.study.diffsim`): the evaluated checkpoints as
a CSV, a summary per method (its final checkpoints over seeds, how many seeds reach the paper's level and when), a
figure of reward and success against wall-clock and against env-steps, and REPORT.md over every realism run so far."""

from __future__ import annotations

import csv
import io
import json
import pathlib

import numpy as np

from newton_servo.runio import atomic_write_json, atomic_write_text

COLUMNS = ("method", "seed", "iteration", "env_steps", "wall_s", "reward", "success", "survival", "center_error",
           "depth_error", "model_reward", "model_survival")
LABELS = {"apg": "APG", "shac": "SHAC", "ppo": "PPO"}


def summarise_method(rows: list[dict], seeds: tuple[int, ...]) -> dict:
    """The final checkpoints' mean and spread over seeds; the seeds at the paper's level at their end and at any
    evaluated checkpoint, with the wall-clock and env-steps of each seed's first such checkpoint."""
    from newton_servo.study.diffsim import at_paper_level  # noqa: PLC0415 (the module imports this one lazily)

    finals, firsts = [], []
    for seed in seeds:
        mine = sorted((r for r in rows if r["seed"] == seed), key=lambda r: r["iteration"])
        if not mine:
            continue
        finals.append(mine[-1])
        first = next((r for r in mine if at_paper_level(r)), None)
        if first is not None:
            firsts.append(first)

    def spread(key, rs):
        v = np.array([r[key] for r in rs], dtype=np.float64)
        return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0} if v.size else None

    return {
        "seeds": len(finals),
        "final": {k: spread(k, [r for r in finals if k in r]) for k in (
            "reward", "success", "survival", "depth_error", "wall_s", "env_steps", "model_reward", "model_survival")},
        "final_at_level": sum(at_paper_level(r) for r in finals),
        "ever_at_level": len(firsts),
        "first_level_wall_s": [r["wall_s"] for r in firsts],
        "first_level_env_steps": [r["env_steps"] for r in firsts],
    }


def _fmt(stat, digits: int, scale: float = 1.0) -> str:
    if stat is None:
        return "-"
    return f"{stat['mean'] * scale:.{digits}f} ± {stat['std'] * scale:.{digits}f}"


def summary_table(summary: dict) -> str:
    """The Markdown table of one realism's summary."""
    lines = ["| method | seeds | reward | success | survival [%] | depth error [m] | training [s] | env-steps | "
             "seeds at the level, end | ever | first at the level [s] | [env-steps] |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for method, s in summary["methods"].items():
        f = s["final"]
        first_s = ", ".join(f"{w:.0f}" for w in s["first_level_wall_s"]) or "-"
        first_n = ", ".join(f"{n / 1e6:.1f} M" for n in s["first_level_env_steps"]) or "-"
        steps = f"{f['env_steps']['mean'] / 1e6:.1f} M" if f["env_steps"] else "-"
        lines.append(f"| {LABELS.get(method, method)} | {s['seeds']} | {_fmt(f['reward'], 2)} | "
                     f"{_fmt(f['success'], 3)} | {_fmt(f['survival'], 0, 100)} | {_fmt(f['depth_error'], 2)} | "
                     f"{_fmt(f['wall_s'], 0)} | {steps} | {s['final_at_level']}/{s['seeds']} | "
                     f"{s['ever_at_level']}/{s['seeds']} | {first_s} | {first_n} |")
    gap = [(m, s["final"]) for m, s in summary["methods"].items() if s["final"].get("model_reward")]
    if gap:
        lines += ["", "The gap between the differentiable model the policy trained on and the evaluation, at the runs' "
                  "last checkpoints (the same episodes flown in the model: `model_reward`, `model_survival`):", "",
                  "| method | reward, rasterised | reward, model | survival, rasterised [%] | survival, model [%] |",
                  "|---|---:|---:|---:|---:|"]
        lines += [f"| {LABELS.get(m, m)} | {_fmt(f['reward'], 2)} | {_fmt(f['model_reward'], 2)} | "
                  f"{_fmt(f['survival'], 0, 100)} | {_fmt(f['model_survival'], 0, 100)} |" for m, f in gap]
    return "\n".join(lines)


def _plot(table: list[dict], path: pathlib.Path, title: str) -> None:
    import matplotlib  # noqa: PLC0415 (only the report draws)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    colours = {"apg": "tab:blue", "shac": "tab:orange", "ppo": "tab:green"}
    for (i, metric), (j, x) in ((a, b) for a in enumerate(("reward", "success")) for b in enumerate(("wall_s",
                                                                                                   "env_steps"))):
        ax = axes[i][j]
        for method in dict.fromkeys(r["method"] for r in table):
            for k, seed in enumerate(sorted({r["seed"] for r in table if r["method"] == method})):
                rs = sorted((r for r in table if r["method"] == method and r["seed"] == seed),
                            key=lambda r: r["iteration"])
                ax.plot([r[x] for r in rs], [r[metric] for r in rs], "o-", ms=3, lw=1, alpha=0.8,
                        color=colours.get(method), label=LABELS.get(method, method) if k == 0 else None)
        ax.set_xscale("log")
        ax.set_xlabel("training wall-clock [s]" if x == "wall_s" else "env-steps")
        ax.set_ylabel(metric)
        if metric == "success":
            ax.axhline(0.38, color="grey", ls="--", lw=0.8)
        ax.grid(alpha=0.3)
    axes[0][0].legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_outputs(cfg, table: list[dict], machine: str, commit: str) -> dict:
    """`curves_<realism>.csv`, `summary_<realism>.json`, `curves_<realism>.png`, then REPORT.md over every realism's
    summary in `cfg.out`."""
    out = pathlib.Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(COLUMNS), extrasaction="ignore")
    w.writeheader()
    for row in table:
        w.writerow(row)
    atomic_write_text(out / f"curves_{cfg.realism}.csv", buf.getvalue())
    summary = {"realism": cfg.realism, "machine": machine, "commit": commit, "device": cfg.device,
               "episodes": cfg.episodes, "eval_seed": cfg.eval_seed, "diff_num_envs": cfg.diff_num_envs,
               "diff_iterations": cfg.diff_iterations, "ppo_budget": cfg.ppo_budget, "overrides": cfg.overrides,
               "methods": {m: summarise_method([r for r in table if r["method"] == m], tuple(cfg.seeds))
                           for m in cfg.methods}}
    atomic_write_json(out / f"summary_{cfg.realism}.json", summary)
    _plot(table, out / f"curves_{cfg.realism}.png", f"hard static, {cfg.realism}: {machine}")
    write_report(out)
    return summary


def write_report(out: pathlib.Path) -> None:
    """REPORT.md from every `summary_*.json` in `out`."""
    parts = ["# APG, SHAC and PPO on the hard static task", "",
             "Written by `scripts/diffsim_study.py` from its runs (`runs/`). Each run's checkpoints are evaluated with "
             "the standard protocol: the hard static setting, rasterised, one run of the stated episodes from the "
             "stated seed, in the run's own realism. *The level* is the paper's: success >= 0.38 with survival >= "
             "97 %. 'end' counts the seeds whose last checkpoint is at the level; 'ever' those with any evaluated "
             "checkpoint at it, and the two columns after give each such seed's first one. Training time is the "
             "iterations' own (collection and update), without checkpoints and evaluations. Mean ± std over seeds.",
             ""]
    for path in sorted(out.glob("summary_*.json")):
        s = json.loads(path.read_text())
        parts += [f"## {s['realism']}", "",
                  f"{s['machine']}, commit {s['commit']}; APG and SHAC: {s['diff_iterations']} windows of 64 steps of "
                  f"{s['diff_num_envs']} environments{', ' + json.dumps(s['overrides']) if s['overrides'] else ''}; "
                  f"PPO: {s['ppo_budget']:,} env-steps, the Visual curriculum; {s['episodes']} episodes from seed "
                  f"{s['eval_seed']} per checkpoint.", "", summary_table(s), "",
                  f"![curves](curves_{s['realism']}.png)", ""]
    atomic_write_text(out / "REPORT.md", "\n".join(parts))
