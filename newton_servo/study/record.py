"""What made a study, for its report: code, machines, physics settings, and the timing record of each of its parts
(`timing.json`, kept as the parts run: a part's runs are added as each finishes)."""

from __future__ import annotations

import json
import pathlib
import threading
import time

from newton_servo.devices import machine_name
from newton_servo.evaluation.settings import shared_settings
from newton_servo.runio import atomic_write_json, read_json, short_revision
from newton_servo.study.jobs import BESIDE_TRAINING, StudyConfig, eval_jobs, eval_path, run_dir, training_jobs

RUN_RECORD = ("config.json", "curves.csv")
"""What a study's report reads of each training run's folder, and all that git keeps of it (.gitignore): the run's
config and git revision, and its curves; not its checkpoints, policies or TensorBoard events."""


def run_recorded(path) -> bool:
    """Whether the run folder `path` holds what the report reads of it (`RUN_RECORD`)."""
    return all((pathlib.Path(path) / name).is_file() for name in RUN_RECORD)


class Timing:
    """The timing record of the study (or sweep) in folder `out`: its training and evaluation parts."""

    def __init__(self, out):
        self.path = pathlib.Path(out) / "timing.json"
        self.data = read_timing(out)
        self._lock = threading.Lock()  # runs finish in several threads at once

    def write(self) -> None:
        with self._lock:
            atomic_write_json(self.path, self.data)

    def train_part(self, cfg: StudyConfig) -> dict:
        """A new training part (entered into the record when its first run finishes)."""
        return {"runs": 0, "wall_s": 0.0, "per_run_s": [], "jobs": cfg.jobs, "budget": cfg.budget_env_steps,
                **stamp(cfg, time.time())}

    def add_run(self, part: dict, wall_s: float, started: float) -> None:
        """A run of `part` finished after `wall_s` [s]; the part began at `started`. Written at once."""
        with self._lock:
            if not part["runs"]:
                self.data.setdefault("train_parts", []).append(part)
            part["runs"] += 1
            part["per_run_s"].append(wall_s)
            part["wall_s"] = time.time() - started
            part["ended"] = clock(time.time())
            atomic_write_json(self.path, self.data)

    def add_eval_part(self, cfg: StudyConfig, wall_s: float, done: int, replaced: int = 0, what: str = "") -> None:
        """One evaluation part, if it evaluated anything."""
        if done:
            with self._lock:
                self.data.setdefault("eval_parts", []).append(
                    {"wall_s": wall_s, "evals": done, **stamp(cfg, time.time() - wall_s), "ended": clock(time.time()),
                     **({"what": what} if what else {}), **({"replaced": replaced} if replaced else {})})


def read_timing(out) -> dict:
    """The timing record of the study (or sweep) in folder `out`; empty where there is none yet."""
    path = pathlib.Path(out) / "timing.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def stamp(cfg: StudyConfig, started: float) -> dict:
    """Where, when (it started, UTC) and with what code a part of the study ran (for its timing record)."""
    if cfg.ray is not None:  # the work ran on the cluster's nodes, not on this machine
        from newton_servo.study.cluster import describe  # noqa: PLC0415 (imports Ray)

        return {"device": cfg.device, "card": cfg.device, "machine": describe(cfg.ray), "ray": True,
                "started": clock(started), "commit": short_revision()}
    card = machine_name(cfg.device) if cfg.device.startswith("cuda") else cfg.device
    return {"device": cfg.device, "card": card, "machine": machine_name("cpu"),
            "started": clock(started), "commit": short_revision()}


def clock(t: float) -> str:
    return time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(t))


def _commits(records: list[dict | None], what: str) -> str:
    """'abc1234567 (30 runs), def... (5 runs, ...)' from saved {"commit", "dirty"} records (None: not recorded)."""
    counts: dict[tuple[str, bool], int] = {}
    for git in records:
        key = (git["commit"][:10], bool(git.get("dirty"))) if git else ("unrecorded", False)
        counts[key] = counts.get(key, 0) + 1
    return ", ".join(f"{c} ({n} {what}{'s' * (n > 1)}{', recorded as made with uncommitted changes' if dirty else ''})"
                     for (c, dirty), n in sorted(counts.items()))


def run_commits(cfg: StudyConfig) -> str:
    """The commits the training runs were made at."""
    return _commits([read_json(run_dir(cfg, r) / "config.json", "git") for r in training_jobs(cfg)], "run")


def eval_commits(cfg: StudyConfig) -> str:
    """The commits the evaluations on disk were made at (older ones did not record it)."""
    return _commits([read_json(eval_path(cfg, job), "git") for job in eval_jobs(cfg)], "evaluation")


def physics(env: dict) -> str:
    """'semi_implicit solver, 2 x 0.01 s substeps, rasterised cues' from a saved environment config."""
    sim, per = env.get("sim", {}), env.get("perception", {})
    return (f"{sim.get('solver', '?')} solver, {sim.get('decimation', '?')} x {sim.get('physics_dt_s', '?')} s "
            f"substeps, {per.get('mode', '?')} cues")


def environments(cfg: StudyConfig) -> tuple[str, str, bool]:
    """(training physics, evaluation physics, whether every evaluation shares one environment): each as the
    distinct settings found, with how many runs or evaluations used them where there are several."""
    train: dict[str, int] = {}
    for run in training_jobs(cfg):
        env = read_json(run_dir(cfg, run) / "config.json", "train", "env")
        key = physics(env) if env else "unrecorded"
        train[key] = train.get(key, 0) + 1
    evals: dict[str, int] = {}
    shared = set()
    for job in eval_jobs(cfg):
        env = read_json(eval_path(cfg, job), "config", "env") or {}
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
        jobs = ", as Ray tasks" if p.get("ray") else f", {at_once} at once" if at_once > 1 else ""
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
