"""What made a finished study, for its report: code, machines, physics settings and the time of each part."""

from __future__ import annotations

import json
import pathlib

from newton_servo.eval_env import shared_settings
from newton_servo.study_jobs import BESIDE_TRAINING, StudyConfig, eval_jobs, eval_path, run_name, training_jobs


def _commits(records: list[dict | None], what: str) -> str:
    """'abc1234567 (30 runs), def... (5 runs, ...)' from saved {"commit", "dirty"} records (None: not recorded)."""
    counts: dict[tuple[str, bool], int] = {}
    for git in records:
        key = (git["commit"][:10], bool(git.get("dirty"))) if git else ("unrecorded", False)
        counts[key] = counts.get(key, 0) + 1
    return ", ".join(f"{c} ({n} {what}{'s' * (n > 1)}{', recorded as made with uncommitted changes' if dirty else ''})"
                     for (c, dirty), n in sorted(counts.items()))


def _load(path: pathlib.Path, *keys):
    try:
        data = json.loads(path.read_text())
        for k in keys:
            data = data[k]
        return data
    except (OSError, ValueError, KeyError, TypeError):
        return None


def run_commits(cfg: StudyConfig) -> str:
    """The commits the training runs were made at."""
    return _commits([_load(pathlib.Path(cfg.out) / "runs" / run_name(*j) / "config.json", "git")
                     for j in training_jobs(cfg)], "run")


def eval_commits(cfg: StudyConfig) -> str:
    """The commits the evaluations on disk were made at (older ones did not record it)."""
    return _commits([_load(eval_path(cfg, a, c), "git") for a, c in eval_jobs(cfg)], "evaluation")


def physics(env: dict) -> str:
    """'semi_implicit solver, 2 x 0.01 s substeps, rasterised cues' from a saved environment config."""
    sim, per = env.get("sim", {}), env.get("perception", {})
    return (f"{sim.get('solver', '?')} solver, {sim.get('decimation', '?')} x {sim.get('physics_dt_s', '?')} s "
            f"substeps, {per.get('mode', '?')} cues")


def environments(cfg: StudyConfig) -> tuple[str, str, bool]:
    """(training physics, evaluation physics, whether every evaluation shares one environment): each as the
    distinct settings found, with how many runs or evaluations used them where there are several."""
    train: dict[str, int] = {}
    for job in training_jobs(cfg):
        env = _load(pathlib.Path(cfg.out) / "runs" / run_name(*job) / "config.json", "train", "env")
        key = physics(env) if env else "unrecorded"
        train[key] = train.get(key, 0) + 1
    evals: dict[str, int] = {}
    shared = set()
    for agent, cond in eval_jobs(cfg):
        env = _load(eval_path(cfg, agent, cond), "config", "env") or {}
        evals[physics(env)] = evals.get(physics(env), 0) + 1
        shared.add(json.dumps(shared_settings(env), sort_keys=True))
    fmt = lambda d, what: "; ".join(f"{k} ({n} {what})" if len(d) > 1 else k for k, n in d.items())  # noqa: E731
    return fmt(train, "runs"), fmt(evals, "evaluations"), len(shared) == 1


def _where(p: dict) -> str:
    card = p.get("card", p["device"])
    host = p.get("machine", "CPU not recorded")
    return f"{p['device']}" + (f" ({card})" if card != p["device"] else "") + f", {host}"


def _when(p: dict) -> str:
    if "started" in p:
        span = p["started"] + (f" to {p['ended'][11:]}" if p.get("ended") else "")
    else:  # older code stamped one time, which versions took at the start or at the end of the part
        span = f"recorded {p.get('date', '?')} (start or end not recorded)"
    return span + (f", commit {p['commit']}" if p.get("commit") else "")


def parts_table(timing: dict) -> str:
    """One Markdown row per part of the study: what it did, how long, where and when."""
    rows = ["| part | work | minutes | on | when |", "|---|---|---|---|---|"]
    for i, p in enumerate(timing.get("train_parts", []), 1):
        per = p.get("per_run_s") or []
        lo, hi = (f"{min(per):.0f}", f"{max(per):.0f}") if per else ("", "")
        each = f"; {lo if lo == hi else f'{lo}-{hi}'} s per run" if per else ""
        each += f", {p['budget']:,} env-steps each" if p.get("budget") else ""
        at_once = min(p.get("jobs", 1), p["runs"])  # the last part of a study may have fewer runs than slots
        jobs = f", {at_once} at once" if at_once > 1 else ""
        rows.append(f"| training {i} | {p['runs']} run{'' if p['runs'] == 1 else 's'}{jobs}{each} | {p['wall_s'] / 60:.1f} | {_where(p)} | {_when(p)} |")
    for i, p in enumerate(timing.get("eval_parts", []), 1):
        what = f"{p['evals']} evaluations" if "evals" in p else "evaluations (count not recorded)"
        what += f" ({p['what']})" if p.get("what") else ""
        what += f", {p['replaced']} of them replacing older ones" if p.get("replaced") else ""
        rows.append(f"| evaluation {i} | {what} | {p['wall_s'] / 60:.1f} | {_where(p)} | {_when(p)} |")
    return "\n".join(rows)


def wall_clock(timing: dict) -> str:
    train_s = sum(p["wall_s"] for p in timing.get("train_parts", []))
    eval_s = sum(p["wall_s"] for p in timing.get("eval_parts", []))
    overlap_s = sum(p["wall_s"] for p in timing.get("eval_parts", []) if p.get("what") == BESIDE_TRAINING)
    return (f"training {train_s / 60:.1f} min, evaluation {eval_s / 60:.1f} min"
            f"{' (%.1f min of it alongside the training)' % (overlap_s / 60) if overlap_s else ''}, "
            f"{(train_s + eval_s - overlap_s) / 60:.1f} min in all")


def machines(timing: dict) -> str:
    """The devices the parts ran on, saying plainly when no GPU was used."""
    parts = timing.get("train_parts", []) + timing.get("eval_parts", [])
    cards = sorted({p.get("card", p["device"]) for p in parts if p["device"].startswith("cuda")})
    hosts = sorted({p["machine"] for p in parts if p.get("machine")})
    text = f"GPU {', '.join(cards)}" if cards else "CPU only (no GPU)"
    return text + (f"; CPU {', '.join(hosts)}" if hosts else "")
