"""Kernel parameter bundles from the run config, filled by field name: constant task values and run-time parameters.

Each field of a Warp struct comes from `derived` (values computed here) when it is there, and otherwise from the one
source among the config dataclasses that has an attribute of its name (properties count); a field that no source or
more than one source has is an error, so a field added to a struct must be added to the config too.
"""

from __future__ import annotations

import math

from newton_servo.config import ConditionsConfig, EnvConfig, TaskParams
from newton_servo.kernels.params import MOTION_CODES, RuntimeParams, TaskConsts
from newton_servo.sim.model import ServoModel


def fill_struct(struct_type, *sources, derived: dict | None = None):
    """A `struct_type` instance with every field set by name from `derived` or from exactly one of `sources`."""
    out = struct_type()
    derived = derived or {}
    for name in struct_type.vars:
        if name in derived:
            setattr(out, name, derived[name])
            continue
        found = [s for s in sources if hasattr(s, name)]
        if len(found) != 1:
            have = ", ".join(type(s).__name__ for s in found) or "none of " + ", ".join(type(s).__name__ for s in sources)
            raise TypeError(f"{struct_type.__name__}.{name} must come from exactly one config source ({have})")
        setattr(out, name, getattr(found[0], name))
    return out


def make_task_consts(cfg: EnvConfig, servo: ServoModel) -> TaskConsts:
    """What stays fixed for an environment's life: timing, thrust, reset, termination, reward."""
    return fill_struct(TaskConsts, cfg.sim, cfg.reset, cfg.termination, cfg.reward, cfg.perception,
                       derived={"max_thrust_n": servo.scene.thrust_to_weight * servo.mass_kg * servo.gravity_mps2})


def make_runtime_params(task: TaskParams, conditions: ConditionsConfig, policy_dt_s: float) -> RuntimeParams:
    """What a curriculum or an evaluation condition may change between steps (durations in policy steps of
    `policy_dt_s`)."""
    c = conditions
    return fill_struct(RuntimeParams, task, conditions,
                       derived={"motion": MOTION_CODES[c.motion],
                                "motion_omega_rad_s": 2.0 * math.pi * c.motion_freq_hz,
                                "jump_angle_min_rad": math.radians(c.jump_angle_deg[0]),
                                "jump_angle_max_rad": math.radians(c.jump_angle_deg[1]),
                                "jump_time_min_s": c.jump_time_s[0], "jump_time_max_s": c.jump_time_s[1],
                                "evasive_height_min_m": c.evasive_height_m[0],
                                "evasive_height_max_m": c.evasive_height_m[1],
                                "occlusion_steps": int(round(c.occlusion_s / policy_dt_s)),
                                "occlusion_time_min_s": c.occlusion_time_s[0],
                                "occlusion_time_max_s": c.occlusion_time_s[1],
                                "reacquire_window_steps": max(1, int(round(c.reacquire_window_s / policy_dt_s)))})
