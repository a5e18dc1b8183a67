"""Evaluation-time conditions (SPEC 7.3-7.5, issue 27): target motion, perturbations, target-loss events.

A condition changes at run time (`ServoEnv.set_conditions`) without a rebuild, with one exception: an environment
draws an occluder only where it was built with `occlusion_s > 0` (the occluder is a body of its Newton model).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

MotionMode = Literal["static", "lateral", "helix", "jump", "evasive"]
"""How the target (and a moving distractor) moves: SPEC 7.3's static, lateral and helix paths; `jump` (once per
episode the target leaps out of the field of view and stays there); `evasive` (it flees the camera's axis)."""
Perturbation = Literal["none", "action", "visual", "dropout", "occlusion"]
"""Evaluation-time perturbations (SPEC 7.4, issue 27): none, Gaussian action noise, Gaussian cue noise, cue dropout,
an occluder that hides the target for `occlusion_s`."""


@dataclass(frozen=True)
class ConditionsConfig:
    """Evaluation-time conditions (SPEC 7.3-7.5, issue 27); the defaults are nominal."""

    motion: MotionMode = "static"
    motion_freq_hz: float = 0.25
    lateral_amplitude_m: float = 0.60
    helix_depth_amplitude_m: float = 0.45
    helix_vertical_amplitude_m: float = 0.35
    action_noise_std: float = 0.0
    """Gaussian noise added to the normalised action before clipping and smoothing."""
    cue_noise_std: float = 0.0
    """Gaussian noise added to the observed cue (u, v, d) when visible."""
    cue_dropout_prob: float = 0.0
    """Probability per step that the observed cue is removed (zeroed, as not visible)."""
    focal_scale: float = 1.0
    """Scale of the camera's focal length at evaluation."""
    jump_angle_deg: tuple[float, float] = (50.0, 80.0)
    """`jump`: the target leaps to this angle off the camera's axis (uniform in the range, left or right at random),
    about the drone's vertical, at the same horizontal distance and height offset. The default camera's horizontal
    half field of view is 37.6 deg, so every jump leaves the view."""
    jump_time_s: tuple[float, float] = (2.0, 5.0)
    """`jump`: when in the episode the jump happens (uniform) [s]."""
    jump_prob: float = 1.0
    """`jump`: the probability that an episode has a jump (training mixes jumping and static episodes)."""
    evasive_speed_mps: float = 0.5
    """`evasive`: the target's speed, always away from the camera's axis [m/s]."""
    evasive_turn_rate_rad_s: float = 1.0
    """`evasive`: the most its velocity turns per second towards the direction away from the axis [rad/s]."""
    evasive_height_m: tuple[float, float] = (0.5, 3.0)
    """`evasive`: the target stays within these heights (its vertical speed is cut at a bound) [m]."""
    occlusion_s: float = 0.0
    """How long an occluder hides the target, once per episode [s] (0: no occluder). The occluder (a grey sphere
    larger than the target, `OCCLUDER_RADIUS_SCALE`) moves onto the line of sight, halfway between camera and target,
    and stays on it for `occlusion_s`, then leaves."""
    occlusion_time_s: tuple[float, float] = (2.0, 5.0)
    """When the occlusion starts (uniform) [s]."""
    occlusion_prob: float = 1.0
    """The probability that an episode has an occlusion."""
    reacquire_window_s: float = 2.0
    """A target lost (no longer visible) counts as re-acquired when the cue is back on it within this [s]."""


OCCLUDER_RADIUS_SCALE = 1.5
"""The occluder's radius over the target's largest (randomised) radius: halfway along the line of sight a sphere of
half the target's radius would just cover it."""


def _range_ok(r, lo: float = 0.0, hi: float = float("inf")) -> bool:
    return len(r) == 2 and lo <= r[0] <= r[1] <= hi


def conditions_checks(c: ConditionsConfig) -> list[tuple[bool, str]]:
    """(ok, message) of each check of a ConditionsConfig (`validate_env_config` runs them)."""
    from newton_servo.config import choices  # noqa: PLC0415 (the package's __init__ imports this module)

    return [
        (c.motion in choices(MotionMode), f"conditions.motion must be one of {', '.join(choices(MotionMode))}, got '{c.motion}'"),
        (c.action_noise_std >= 0.0, f"conditions.action_noise_std must be >= 0, got {c.action_noise_std}"),
        (c.cue_noise_std >= 0.0, f"conditions.cue_noise_std must be >= 0, got {c.cue_noise_std}"),
        (0.0 <= c.cue_dropout_prob <= 1.0, f"conditions.cue_dropout_prob must be in [0, 1], got {c.cue_dropout_prob}"),
        (c.focal_scale > 0.0, f"conditions.focal_scale must be positive, got {c.focal_scale}"),
        (_range_ok(c.jump_angle_deg, 0.0, 180.0), f"conditions.jump_angle_deg must be (lo, hi) with 0 <= lo <= hi <= 180, got {c.jump_angle_deg}"),
        (_range_ok(c.jump_time_s), f"conditions.jump_time_s must be (lo, hi) with 0 <= lo <= hi, got {c.jump_time_s}"),
        (0.0 <= c.jump_prob <= 1.0, f"conditions.jump_prob must be in [0, 1], got {c.jump_prob}"),
        (c.evasive_speed_mps >= 0.0, f"conditions.evasive_speed_mps must be >= 0, got {c.evasive_speed_mps}"),
        (c.evasive_turn_rate_rad_s > 0.0, f"conditions.evasive_turn_rate_rad_s must be positive, got {c.evasive_turn_rate_rad_s}"),
        (_range_ok(c.evasive_height_m), f"conditions.evasive_height_m must be (lo, hi) with 0 <= lo <= hi, got {c.evasive_height_m}"),
        (c.occlusion_s >= 0.0, f"conditions.occlusion_s must be >= 0, got {c.occlusion_s}"),
        (_range_ok(c.occlusion_time_s), f"conditions.occlusion_time_s must be (lo, hi) with 0 <= lo <= hi, got {c.occlusion_time_s}"),
        (0.0 <= c.occlusion_prob <= 1.0, f"conditions.occlusion_prob must be in [0, 1], got {c.occlusion_prob}"),
        (c.reacquire_window_s > 0.0, f"conditions.reacquire_window_s must be positive, got {c.reacquire_window_s}"),
    ]
