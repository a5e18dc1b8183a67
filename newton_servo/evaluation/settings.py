"""Whether two evaluations met the same environment: the settings every method of a study must share.

An evaluation's saved `config.env` holds fields it sets itself (device and batch size, the agent's observations,
the task and the condition) and the scene file's location and hash (the file is the default scene's, or a run's copy of it);
the rest (physics solver and timing, perception, reward, termination, reset ranges, scene prim names) must match.
"""

from __future__ import annotations

import functools
import json

from newton_servo.config import EnvConfig, to_dict
from newton_servo.runio import read_json

PER_EVALUATION = ("device", "num_envs", "obs", "task", "conditions")
"""Environment fields an evaluation sets itself."""


ADDED_LATER = ("vehicle", "timing", "sensors", "air", "randomization")
"""Config groups added after evaluations were committed (as were fields of other groups: the blob rule's, the reset's
tilt and rates). A record without a group, or without a field of one (added after the record), was made with its
default: every field added to EnvConfig defaults to the behaviour before it."""


@functools.lru_cache(maxsize=1)
def _group_defaults() -> dict:
    saved = json.loads(json.dumps(to_dict(EnvConfig())))
    return {k: v for k, v in saved.items() if isinstance(v, dict) and k not in PER_EVALUATION}


HOW_A_STEP_RUNS = ("use_cuda_graph", "cpu_graph")
"""`sim` fields that choose how a step is launched (as one graph or kernel by kernel), not what it computes: the
graphs give the launches' own results (`tests/sim/test_cpu_graph.py`), so they are not settings an evaluation
shares."""


def shared_settings(env: dict) -> dict:
    """The settings of a saved environment config that every evaluation of a study shares."""
    out = {k: v for k, v in env.items() if k not in PER_EVALUATION}
    for group, defaults in _group_defaults().items():
        saved = out.get(group)
        if isinstance(saved, dict) or group in ADDED_LATER:
            out[group] = {**defaults, **saved} if isinstance(saved, dict) else defaults
    if isinstance(out.get("sim"), dict):
        out["sim"] = {k: v for k, v in out["sim"].items() if k not in HOW_A_STEP_RUNS}
    if isinstance(out.get("scene"), dict):  # the study always uses the default scene; its path is per checkout
        out["scene"] = {k: v for k, v in out["scene"].items() if k not in ("usd_path", "sha256")}
    return out


@functools.lru_cache(maxsize=8)
def current_settings(device: str) -> dict:
    """The shared settings this code evaluates with (EnvConfig's defaults), as they are saved (lists, not tuples).
    Built once per device (a study compares every evaluation with it); do not modify the returned dict."""
    return shared_settings(json.loads(json.dumps(to_dict(EnvConfig(device=device)))))


def saved_settings(path) -> dict | None:
    """The shared settings of the evaluation saved at `path`; None where it records no environment."""
    env = read_json(path, "config", "env")
    return shared_settings(env) if isinstance(env, dict) else None


def differences(have: dict | None, want: dict) -> str:
    """What differs, as 'sim.solver xpbd -> semi_implicit' (at most three, then a count)."""
    if have is None:
        return "no environment recorded"
    have, want = _flat(have), _flat(want)
    diff = [f"{k} {have.get(k, '(none)')} -> {want.get(k, '(none)')}" for k in sorted(set(have) | set(want))
            if have.get(k) != want.get(k)]
    return ", ".join(diff[:3]) + (f" and {len(diff) - 3} more" if len(diff) > 3 else "")


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out
