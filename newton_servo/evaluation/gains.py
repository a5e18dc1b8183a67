"""The classical controllers' frozen gains as a job: tuned under nominal static targets (by search or by gradient),
evaluated on the standard protocol, and merged into the gains file that every later evaluation reads."""

from __future__ import annotations

import json
import pathlib
import time

from newton_servo.config import EnvConfig
from newton_servo.control.agents import make_classical
from newton_servo.control.controllers import ServoGains
from newton_servo.control.diff_tuning import GradConfig, gradient_tune
from newton_servo.control.tuning import CEMConfig, cem_tune
from newton_servo.evaluation.protocol import EvalConfig, evaluate_agent
from newton_servo.runio import atomic_write_json


def tune(kind: str, method: str, env_cfg: EnvConfig, start: ServoGains, start_name: str, cem: CEMConfig,
         grad: GradConfig, progress=print) -> tuple[dict, str]:
    """Tune `kind`'s gains by `method` ('cem' with `cem`, or 'gradient' with `grad`) from `start` (called
    `start_name`): the tuner's result (its "gains", "history", "wall_s") and how the gains were found, in words."""
    if method == "cem":
        res = cem_tune(kind, env_cfg, cem, start=start, progress=progress)
        how = (f"cross-entropy method over log-gains from the {start_name} start: population {cem.population}, "
               f"{cem.elites} elites, {cem.generations} generations, {cem.episodes_per_candidate} episodes per "
               f"candidate (common random numbers), objective = mean episode reward, hard static, seed {cem.seed}")
        return res, how
    res = gradient_tune(kind, env_cfg, grad, start=start, progress=progress)
    return res, res["how"]


def evaluate_gains(kind: str, gains: ServoGains, env_cfg: EnvConfig, episodes: int, runs: int) -> dict:
    """The standard protocol (hard static) for `kind` with `gains`."""
    return evaluate_agent(lambda env: make_classical(kind, env, gains), env_cfg, EvalConfig(episodes=episodes, runs=runs),
                          label=kind)


def gains_entry(res: dict, method: str, how: str, device: str, evaluation: dict, protocol: str,
                evaluation_wall_s: float) -> dict:
    """The gains file's record of one tuning: the gains, how they were found, what they score."""
    return {
        "gains": dict(res["gains"].__dict__),
        "method": method,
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


def record_gains(path, kind: str, method: str, entry: dict, make_default: bool) -> None:
    """Merge `entry` into the gains file (atomically): under its method always, and as the gains evaluations use when
    it is a CEM result, when asked, or when `kind` has none yet."""
    path = pathlib.Path(path)
    data = json.loads(path.read_text()) if path.is_file() else {}
    if method == "cem" or make_default or kind not in data:
        data[kind] = entry
    data.setdefault("by_method", {}).setdefault(kind, {})[method] = entry
    atomic_write_json(path, data)
