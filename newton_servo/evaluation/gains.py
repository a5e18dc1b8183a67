"""The classical controllers' frozen gains as a job: tuned on the tuning task (hard static targets, tilted and
rotating initial states; `control.tuning`) by search or by gradient, evaluated on the standard protocol and on
held-out tuning episodes, and merged into the gains file that every later evaluation reads.

The file keeps every tuning under `by_method[kind]["<method>_<start>_start"]`; the gains evaluations use
(`data[kind]`) are the entry with the highest mean reward on the standard protocol among the tunings made on the
current tuning task (`choose_default`)."""

from __future__ import annotations

import json
import pathlib
import time

from newton_servo.config import EnvConfig
from newton_servo.control.agents import make_classical
from newton_servo.control.controllers import ServoGains
from newton_servo.control.diff_tuning import GradConfig, gradient_tune
from newton_servo.control.tuning import CEMConfig, cem_tune, heldout_score, tuning_env_config, tuning_task_record
from newton_servo.evaluation.protocol import EvalConfig, evaluate_agent
from newton_servo.runio import atomic_write_json


def tune(kind: str, method: str, env_cfg: EnvConfig, start: ServoGains, start_name: str, cem: CEMConfig,
         grad: GradConfig, progress=print) -> tuple[dict, str]:
    """Tune `kind`'s gains by `method` ('cem' with `cem`, or 'gradient' with `grad`) from `start` (called
    `start_name`): the tuner's result (its "gains", "history", "wall_s") and how the gains were found, in words."""
    task_cfg = tuning_env_config(env_cfg)
    if method == "cem":
        res = cem_tune(kind, task_cfg, cem, start=start, progress=progress)
        how = (f"cross-entropy method over log-gains from the {start_name} start: population {cem.population}, "
               f"{cem.elites} elites, {cem.generations} generations, {cem.episodes_per_candidate} episodes per "
               f"candidate (common random numbers), objective = mean episode reward on the tuning task, seed {cem.seed}")
        return res, how
    res = gradient_tune(kind, task_cfg, grad, start=start, progress=progress)
    return res, res["how"]


def evaluate_gains(kind: str, gains: ServoGains, env_cfg: EnvConfig, episodes: int, runs: int) -> dict:
    """The standard protocol (hard static) for `kind` with `gains`."""
    return evaluate_agent(lambda env: make_classical(kind, env, gains), env_cfg, EvalConfig(episodes=episodes, runs=runs),
                          label=kind)


def heldout_scores(kind: str, start: ServoGains, gains: ServoGains, env_cfg: EnvConfig, episodes: int = 200) -> dict:
    """Mean reward of the start and of the tuned gains on held-out episodes of the tuning task."""
    s0, s1 = heldout_score(kind, [start, gains], env_cfg, episodes)
    return {"episodes": episodes, "start": float(s0), "tuned": float(s1)}


def gains_entry(res: dict, method: str, how: str, device: str, evaluation: dict, protocol: str,
                evaluation_wall_s: float, heldout: dict | None = None, start: str = "hand") -> dict:
    """The gains file's record of one tuning: the gains, how they were found (and on which task), what they score."""
    return {
        "gains": dict(res["gains"].__dict__),
        "method": method,
        "start": start,
        "tuning_task": tuning_task_record(),
        "heldout_tuning_reward": heldout,
        "how": how,
        "tuning_wall_s": res["wall_s"],
        "device": device,
        "search_score": res.get("search_score"),
        "evaluation": {k: {"mean": v["mean"], "std": v["std"]} for k, v in evaluation["metrics"].items()
                       if not k.startswith("term/")},
        "evaluation_protocol": protocol,
        "evaluation_wall_s": evaluation_wall_s,
        "history": res["history"],
        "date": time.strftime("%Y-%m-%d"),
    }


def entry_key(method: str, start: str) -> str:
    """The key of a tuning in the file's `by_method[kind]`: 'cem_hand_start', 'gradient_naive_start'."""
    return f"{method}_{start}_start"


def record_gains(path, kind: str, entry: dict) -> str:
    """Merge `entry` into the gains file (atomically) under its method and start, then make the best tuning on the
    current tuning task the gains evaluations use; returns the chosen entry's key."""
    path = pathlib.Path(path)
    data = json.loads(path.read_text()) if path.is_file() else {}
    tunings = data.setdefault("by_method", {}).setdefault(kind, {})
    tunings[entry_key(entry["method"], entry.get("start", "hand"))] = entry
    key = choose_default(tunings)
    data[kind] = {**tunings[key], "chosen_as_default_because": (
        f"highest mean reward on the standard evaluation ({tunings[key]['evaluation_protocol']}) of the tunings on "
        f"the current tuning task: {', '.join(k for k in tunings if _current(tunings[k]))}")}
    atomic_write_json(path, data)
    return key


def _current(entry: dict) -> bool:
    return entry.get("tuning_task") == tuning_task_record()


def choose_default(tunings: dict) -> str:
    """The key of the tuning with the highest standard-protocol reward among those on the current tuning task (all
    of them when none is)."""
    pool = [k for k, e in tunings.items() if _current(e)] or list(tunings)
    return max(pool, key=lambda k: tunings[k]["evaluation"]["reward"]["mean"])
