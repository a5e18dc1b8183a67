"""Flight realism: the actuator model, timing, sensor noise and air (issue 26). Every default is the ideal vehicle of
SPEC 3 (a body wrench source, no lag, no latency, perfect sensors, still air), so the paper's study reproduces
exactly; a named preset (`newton_servo.config.presets`) turns them on together.

The vehicle's own geometry and motors (arm length, torque-to-thrust ratio, motor time constants) are attributes of
the drone prim in the USD scene, like its mass and thrust-to-weight ratio (SPEC 1): see `newton_servo.sim.scene`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

ActuatorKind = Literal["ideal", "rotors"]


@dataclass(frozen=True)
class VehicleConfig:
    """How the smoothed action becomes a wrench on the body."""

    actuator: ActuatorKind = "ideal"
    """`ideal`: the collective thrust and body moments of SPEC 3, applied as they are. `rotors`: an X-configuration
    mixer to four rotor thrusts, each limited to [0, T_max / 4] (yaw gives first, then the collective thrust, then
    roll and pitch are scaled: `newton_servo.kernels.actuators`), yaw moment from the torque-to-thrust ratio, and
    a first-order motor lag with the scene's rise and fall time constants."""


@dataclass(frozen=True)
class TimingConfig:
    """Delays and rates, in policy steps (0: none)."""

    cue_latency_steps: int = 0
    """The policy sees the image cue (u, v, d) of this many steps before."""
    proprio_latency_steps: int = 0
    """The policy sees the body velocity, rates and gravity direction of this many steps before."""
    action_latency_steps: int = 0
    """An action acts this many steps after the policy gives it (zeros, the reset action, before)."""
    camera_period_steps: int = 1
    """The cue is measured every this many policy steps (from each episode's start) and holds in between."""


@dataclass(frozen=True)
class SensorConfig:
    """Noise on what the vehicle measures of itself, per policy step (0: exact)."""

    gyro_noise_std_rad_s: float = 0.0
    """White noise on each body rate [rad/s]."""
    gyro_bias_walk_std_rad_s: float = 0.0
    """Per-step increment of each rate's random-walk bias [rad/s] (the bias starts at 0 each episode)."""
    velocity_noise_std_mps: float = 0.0
    """White noise on each body-velocity component of the velocity estimate [m/s]."""
    gravity_noise_std: float = 0.0
    """White noise on each component of the unit gravity direction, renormalised after (the attitude estimate)."""


@dataclass(frozen=True)
class AirConfig:
    """Drag against the air and wind, in the world frame (0: still air, no drag)."""

    drag_linear_n_s_m: float = 0.0
    """Linear drag: F = -k (v - w) [N s/m]."""
    drag_quadratic_n_s2_m2: float = 0.0
    """Quadratic drag: F = -c |v - w| (v - w) [N s^2/m^2]."""
    wind_speed_max_mps: float = 0.0
    """A constant wind per episode, horizontal, of uniform direction and speed in [0, this] [m/s]."""
    gust_std_mps: float = 0.0
    """Gusts on top: an Ornstein-Uhlenbeck process per axis of this stationary std [m/s] ..."""
    gust_time_constant_s: float = 1.0
    """... and this correlation time [s], advanced once per policy step, exactly discretised."""

    @property
    def moving(self) -> bool:
        """Whether there is wind at all."""
        return self.wind_speed_max_mps > 0.0 or self.gust_std_mps > 0.0

    @property
    def active(self) -> bool:
        return self.moving or self.drag_linear_n_s_m > 0.0 or self.drag_quadratic_n_s2_m2 > 0.0


def realism_checks(vehicle: VehicleConfig, timing: TimingConfig, sensors: SensorConfig, air: AirConfig):
    """(condition, message) pairs of a valid realism config, for `validate_env_config`."""
    out = [(vehicle.actuator in ("ideal", "rotors"), f"vehicle.actuator must be ideal or rotors, got {vehicle.actuator!r}")]
    for name in ("cue_latency_steps", "proprio_latency_steps", "action_latency_steps"):
        v = getattr(timing, name)
        out.append((0 <= v <= 50, f"timing.{name} must be an integer in [0, 50], got {v}"))
    out.append((1 <= timing.camera_period_steps <= 50,
                f"timing.camera_period_steps must be in [1, 50], got {timing.camera_period_steps}"))
    for group, cfg in (("sensors", sensors), ("air", air)):
        for name, v in cfg.__dict__.items():
            out.append((v >= 0.0, f"{group}.{name} must be >= 0, got {v}"))
    out.append((air.gust_time_constant_s > 0.0, f"air.gust_time_constant_s must be > 0, got {air.gust_time_constant_s}"))
    return out


OFFSET_LIMITS = {"camera_pitch_deg": 45.0, "target_hue_deg": 180.0}
"""The randomised offsets (not factors) and the largest magnitude each range may reach [deg]."""


@dataclass(frozen=True)
class RandomizationConfig:
    """Per-episode domain randomisation of the vehicle, its camera and the target: each `_scale` a factor, each
    offset an addition, drawn uniformly in [lo, hi] at every reset on the device, from an RNG stream of its own (so
    turning it on leaves the reset and noise draws as they were) as a pure function of that stream and these ranges:
    the same seed replays the same episodes. (1, 1) for a factor, (0, 0) for an offset: off."""

    mass_scale: tuple[float, float] = (1.0, 1.0)
    """The drone's mass, in Newton's model arrays (a payload: the rotors' thrust does not follow it)."""
    inertia_scale: tuple[float, float] = (1.0, 1.0)
    """The drone's inertia tensor, in Newton's model arrays."""
    thrust_scale: tuple[float, float] = (1.0, 1.0)
    """The thrust per unit of action and each rotor's limit: the thrust-to-weight ratio times this over mass_scale."""
    moment_scale: tuple[float, float] = (1.0, 1.0)
    """The body moments per unit of action (SPEC 3's moment scale times this)."""
    motor_tau_scale: tuple[float, float] = (1.0, 1.0)
    """Both motor time constants (the rotor actuator)."""
    camera_pitch_deg: tuple[float, float] = (0.0, 0.0)
    """An offset added to the camera's mount pitch [deg] (up positive; both perception paths)."""
    focal_scale: tuple[float, float] = (1.0, 1.0)
    """The camera's focal length (fx and fy; the principal point stays), on top of the evaluation's
    `conditions.focal_scale`. Rasterised: drawn continuously. Ray-traced: Newton's camera shares one ray set among
    its views, so the draw is rounded to the nearest of `RAY_FOCAL_LEVELS` evenly spaced values of the range (one
    ray set, and one render, each)."""
    target_radius_scale: tuple[float, float] = (1.0, 1.0)
    """The target's size (its shapes' radius or half extents), as the camera sees it (both perception paths)."""
    target_hue_deg: tuple[float, float] = (0.0, 0.0)
    """An offset turning the target's colour around the HSV hue circle (saturation and value kept) [deg]; the
    colour mask still looks for the scene's target hue, within `perception.hue_tolerance_deg`."""

    @property
    def active(self) -> bool:
        return any(tuple(getattr(self, f)) != (1.0, 1.0) for f in self.__dataclass_fields__ if f.endswith("_scale")) \
            or any(tuple(getattr(self, f)) != (0.0, 0.0) for f in OFFSET_LIMITS)

    @property
    def views(self) -> bool:
        """Whether what the camera sees is randomised (focal length, target size or hue), not only the vehicle."""
        return (tuple(self.focal_scale) != (1.0, 1.0) or tuple(self.target_radius_scale) != (1.0, 1.0)
                or tuple(self.target_hue_deg) != (0.0, 0.0))


RAY_FOCAL_LEVELS = 5
"""The focal lengths a ray-traced camera with a randomised focal length renders at (`RandomizationConfig.focal_scale`)."""


def randomization_checks(r: RandomizationConfig):
    out = []
    for name in r.__dataclass_fields__:
        lo, hi = getattr(r, name)
        if name.endswith("_scale"):
            out.append((0.0 < lo <= hi, f"randomization.{name} must be a range 0 < lo <= hi, got {(lo, hi)}"))
        else:
            m = OFFSET_LIMITS[name]
            out.append((-m <= lo <= hi <= m, f"randomization.{name} must be a range -{m:g} <= lo <= hi <= {m:g} deg, "
                                             f"got {(lo, hi)}"))
    return out
