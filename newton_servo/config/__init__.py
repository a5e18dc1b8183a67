"""Run configuration: one frozen dataclass per concern, units in names or docstrings.

The USD scene is the only source of the vehicle's and camera's physical parameters (mass, inertia,
thrust-to-weight ratio, intrinsics, resolution) and of the target; everything else lives here.
Every default the paper leaves open is ours (SPEC.md marks them) and is a field, never a literal in
env or kernel code.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass, field
from typing import Literal

from newton_servo.config.conditions import (  # noqa: F401 (re-exported)
    OCCLUDER_RADIUS_SCALE,
    ConditionsConfig,
    MotionMode,
    Perturbation,
    conditions_checks,
)
from newton_servo.config.realism import (
    AirConfig,
    RandomizationConfig,
    SensorConfig,
    TimingConfig,
    VehicleConfig,
    randomization_checks,
    realism_checks,
)
from newton_servo.config.scene import DEFAULT_SCENE, REPO_ROOT, SceneConfig, file_sha256  # noqa: F401 (re-exported)
from newton_servo.kernels.records import MEMORY, OBSERVATION

ObsVariant = Literal["full", "no_depth", "no_proprio", "state_only", "memory", "mask"]
PerceptionMode = Literal["rasterised", "raytraced"]
BlobRule = Literal["merged", "largest", "nearest"]
CurriculumKind = Literal["direct", "visual", "dynamics", "joint"]

SolverKind = Literal["xpbd", "semi_implicit"]

_CUE = ("u", "v", "d")
_MEMORY = frozenset(MEMORY)
POLICY_COLUMNS: dict[str, tuple[int, ...]] = {
    variant: tuple(i for i, name in enumerate(OBSERVATION + MEMORY) if keep(name)) for variant, keep in (
        ("full", lambda name: name not in _MEMORY),
        ("no_depth", lambda name: name != "d" and name not in _MEMORY),
        ("no_proprio", lambda name: name in _CUE),
        ("state_only", lambda name: name not in _CUE and name not in _MEMORY),
        ("memory", lambda name: True),
        ("mask", lambda name: name not in _CUE and name not in _MEMORY),
    )
}
"""Which of the observation entries [v_b, omega_b, g_b, u, v, d] (`kernels.records.OBSERVATION`, SPEC 3) and the
memory after them [seen, last u, v, d, time since seen] (`kernels.records.MEMORY`, issue 27) each variant keeps.
`mask` keeps the proprioception and sees the target-colour mask as an image beside it (`IMAGE_VARIANTS`)."""
OBS_DIMS: dict[str, int] = {variant: len(cols) for variant, cols in POLICY_COLUMNS.items()}
"""Policy observation size per variant (the 1-D part): 12, 11, 3, 9, 17, 9."""
IMAGE_VARIANTS = frozenset({"mask"})
"""Variants whose policy also sees the (1, H, W) target mask (the observation group `image`) through a CNN."""

CPU_NUM_ENVS = 1024
"""Environments of a training run on a CPU (the main job, the study, the sweeps)."""
GPU_NUM_ENVS = 4096
"""Environments of a training run on a GPU (SPEC 5's PPO: IsaacLab's quadcopter task)."""


def default_num_envs(device: str) -> int:
    """The training environment count for `device`: GPU_NUM_ENVS on CUDA, CPU_NUM_ENVS on the CPU."""
    return GPU_NUM_ENVS if str(device).startswith("cuda") else CPU_NUM_ENVS


def choices(hint) -> tuple[str, ...]:
    """The values of a `Literal` type (`choices(ObsVariant)`), for argument parsers and checks."""
    return typing.get_args(hint)


@dataclass(frozen=True)
class SimConfig:
    """Timing and solver of the physics."""

    physics_dt_s: float = 0.01
    """Physics substep [s]."""
    decimation: int = 2
    """Physics substeps per policy step."""
    episode_length_s: float = 10.0
    """Episode time limit [s]; reaching it is a time-out, not a failure."""
    solver: SolverKind = "semi_implicit"
    """Newton solver, both run with zero angular damping: SemiImplicit (default, half the kernel launches)
    and XPBD (the differentiable rollouts use it: its backward pass matches finite differences) apply the
    same semi-implicit Euler update to a free body's wrench; their trajectories agree to 1e-4 m."""
    use_cuda_graph: bool = True
    """Capture the substeps and cue kernels as one CUDA graph (CUDA devices only)."""
    cpu_graph: bool = True
    """On a CPU, record a step's launches once as a Warp CPU graph (Warp's API capture) and replay it in C++ each
    step, without Python's cost per launch; it gives the launches' own results bit for bit."""

    @property
    def policy_dt_s(self) -> float:
        """Policy step [s]."""
        return self.physics_dt_s * self.decimation

    @property
    def max_episode_steps(self) -> int:
        """Policy steps per episode."""
        return int(round(self.episode_length_s / self.policy_dt_s))


@dataclass(frozen=True)
class PerceptionConfig:
    """Colour segmentation and cue normalisation (SPEC 2)."""

    mode: PerceptionMode = "rasterised"
    """`rasterised` (Warp rasteriser, training default) or `raytraced` (Newton's SensorCamera)."""
    depth_range_m: float = 5.0
    """Depth normalisation: d = depth / depth_range_m."""
    min_visible_px: int = 4
    """The target counts as visible with at least this many mask pixels."""
    hue_tolerance_deg: float = 20.0
    """A pixel matches the target colour when its hue is within this of the target's hue..."""
    min_chroma: float = 0.15
    """...and its chroma (max - min of RGB in [0, 1]) is at least this (lit pixels are darker)."""
    near_clip_m: float = 0.01
    """Nearest forward depth the rasteriser draws [m]."""
    blob: BlobRule = "merged"
    """Which target-coloured pixels make the cue: `merged` (all of them, one centroid: SPEC 2's, the paper's), or one
    8-connected component of the mask: `largest`, or `nearest` the track (`newton_servo.kernels.components`)."""
    blob_depth_step_m: float | None = 0.3
    """`largest` and `nearest`: neighbouring mask pixels whose depths differ by more than this are not joined, so a
    same-colour object in front of another is a component of its own [m] (None: the mask's plain components)."""
    merge_ratio: float = 1.5
    """`nearest`: a selected component with more than this many times the track's pixels is taken as the target
    merged with a same-colour neighbour; the track then keeps its reference (for at most `merge_hold_frames`)."""
    merge_hold_frames: int = 100
    """`nearest`: the most consecutive frames the track keeps its reference while the target is not seen in a merge
    or at its depth [frames]; then it gives the reference up (the largest component next)."""
    depth_gate: float = 0.2
    """`nearest`: a component whose mean depth is more than this fraction of the reference's away from it is not the
    target (a same-colour object in front of it or behind it)."""
    blob_threads: int | None = None
    """`largest` and `nearest` on a GPU: bands of rows (threads) an environment of the blob kernels, at most one a
    row (`newton_servo.kernels.blob_rows`; None: `blob_bands`'s rule). Changes speed, not components."""


@dataclass(frozen=True)
class ResetConfig:
    """Reset distribution of the drone and of the target (SPEC 1)."""

    spawn_height_m: float = 1.5
    yaw_range_rad: float = 0.1
    """Initial yaw uniform in [-yaw_range_rad, yaw_range_rad]."""
    lin_vel_range_mps: float = 0.1
    """Initial linear velocity uniform per axis in [-lin_vel_range_mps, lin_vel_range_mps]."""
    target_min_depth_m: float = 1.0
    """Target depth ahead of the drone uniform in [target_min_depth_m, TaskParams.target_max_depth_m]."""
    tilt_range_rad: float = 0.0
    """Initial roll and pitch each uniform in [-tilt_range_rad, tilt_range_rad] (0: level; the gains' tuning task
    tilts, see `control.tuning.TUNING_RESET`). Drawn after the target, so 0 leaves the random streams as before."""
    ang_vel_range_rad_s: float = 0.0
    """Initial body rates uniform per axis in [-ang_vel_range_rad_s, ang_vel_range_rad_s] [rad/s] (0: at rest)."""


@dataclass(frozen=True)
class TerminationConfig:
    """Flight-failure bounds (SPEC 1)."""

    min_height_m: float = 0.1
    max_height_m: float = 3.5
    min_up_z: float = 0.0
    """Flipped when the body z-axis' world z component falls below this."""
    max_ang_vel_rad_s: float = 100.0
    """Divergence bound: a body rate above this (far beyond any flight, ~5700 deg/s) means the explicit
    integration has blown up (its gyroscopic term is unstable at large rates); the episode ends as
    diverged, like a non-finite state, with a zero reward for that step."""
    max_lin_vel_mps: float = 50.0
    """Divergence bound on the linear speed."""


@dataclass(frozen=True)
class TaskParams:
    """Parameters a curriculum moves at run time (SPEC 5); the defaults are the final (hard) task."""

    target_max_depth_m: float = 5.0
    target_max_lateral_m: float = 1.5
    target_max_vertical_m: float = 1.0
    action_limit: float = 1.0
    """a_max: actions are clipped to [-action_limit, action_limit]."""
    moment_scale_nm: float = 0.003
    """m: body moment = moment_scale_nm * a_tau [N m]."""
    smoothing_alpha: float = 0.1
    """alpha: a~_t = alpha a~_{t-1} + (1 - alpha) a_t."""


@dataclass(frozen=True)
class RewardConfig:
    """Reward terms, weights and success thresholds (SPEC 4)."""

    desired_depth_m: float = 2.0
    center_scale: float = 0.1
    """r_center = visible * exp(-(u^2 + v^2) / center_scale^2)."""
    depth_scale_m: float = 1.0
    """r_depth = visible * exp(-|depth - d*| / depth_scale_m)."""
    safe_height_min_m: float = 0.3
    safe_height_max_m: float = 3.2
    weight_center: float = 4.0
    weight_depth: float = 3.0
    weight_visible: float = 3.0
    weight_ang_vel: float = 0.01
    weight_height: float = 10.0
    success_center_error: float = 0.05
    success_depth_error_m: float = 0.5


@dataclass(frozen=True)
class EnvConfig:
    """Everything that defines one vectorised environment."""

    num_envs: int = CPU_NUM_ENVS
    device: str = "cpu"
    seed: int = 0
    obs: ObsVariant = "full"
    privileged_critic: bool = True
    """The critic also sees the target in the body frame, the noise-free cue depth and visibility."""
    sim: SimConfig = field(default_factory=SimConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    reset: ResetConfig = field(default_factory=ResetConfig)
    termination: TerminationConfig = field(default_factory=TerminationConfig)
    task: TaskParams = field(default_factory=TaskParams)
    reward: RewardConfig = field(default_factory=RewardConfig)
    conditions: ConditionsConfig = field(default_factory=ConditionsConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    air: AirConfig = field(default_factory=AirConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)

    @property
    def num_obs(self) -> int:
        return OBS_DIMS[self.obs]


def replace(cfg, **changes):
    """`dataclasses.replace` that also accepts dotted keys (`"reward.weight_center"`)."""
    nested: dict[str, dict] = {}
    flat: dict = {}
    for key, value in changes.items():
        head, _, rest = key.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            flat[key] = value
    for head, sub in nested.items():
        flat[head] = replace(flat.get(head, getattr(cfg, head)), **sub)
    return dataclasses.replace(cfg, **flat)


def to_dict(cfg) -> dict:
    """A plain (JSON-able) dict of a config tree."""
    return dataclasses.asdict(cfg)


class ConfigError(ValueError):
    """A configuration value out of range; the message names the field."""


def validate_env_config(cfg: EnvConfig) -> None:
    """Refuse values that would make the environment meaningless, naming the field."""
    checks = [
        (isinstance(cfg.num_envs, int) and cfg.num_envs >= 1, f"num_envs must be a positive integer, got {cfg.num_envs}"),
        (cfg.obs in OBS_DIMS, f"obs must be one of {', '.join(OBS_DIMS)}, got '{cfg.obs}'"),
        (cfg.perception.mode in choices(PerceptionMode), f"perception.mode must be rasterised or raytraced, got '{cfg.perception.mode}'"),
        (cfg.perception.blob in choices(BlobRule), f"perception.blob must be merged, largest or nearest, got '{cfg.perception.blob}'"),
        (cfg.sim.physics_dt_s > 0.0, f"sim.physics_dt_s must be positive, got {cfg.sim.physics_dt_s}"),
        (cfg.sim.decimation >= 1, f"sim.decimation must be at least 1, got {cfg.sim.decimation}"),
        (cfg.sim.max_episode_steps >= 1, f"sim.episode_length_s gives no policy step: {cfg.sim.episode_length_s}"),
        (cfg.sim.solver in choices(SolverKind), f"sim.solver must be xpbd or semi_implicit, got '{cfg.sim.solver}'"),
        (cfg.perception.depth_range_m > 0.0, f"perception.depth_range_m must be positive, got {cfg.perception.depth_range_m}"),
        (cfg.perception.merge_ratio > 1.0, f"perception.merge_ratio must be above 1, got {cfg.perception.merge_ratio}"),
        (cfg.perception.merge_hold_frames >= 0, f"perception.merge_hold_frames must be >= 0, got {cfg.perception.merge_hold_frames}"),
        (cfg.perception.blob_depth_step_m is None or cfg.perception.blob_depth_step_m > 0.0, f"perception.blob_depth_step_m must be positive (or null), got {cfg.perception.blob_depth_step_m}"),
        (cfg.perception.depth_gate > 0.0, f"perception.depth_gate must be positive, got {cfg.perception.depth_gate}"),
        (cfg.perception.blob_threads is None or cfg.perception.blob_threads >= 1, f"perception.blob_threads must be at least 1 (or null), got {cfg.perception.blob_threads}"),
        (cfg.perception.min_visible_px >= 1, f"perception.min_visible_px must be at least 1, got {cfg.perception.min_visible_px}"),
        (0.0 < cfg.task.action_limit <= 1.0, f"task.action_limit must be in (0, 1], got {cfg.task.action_limit}"),
        (0.0 <= cfg.task.smoothing_alpha < 1.0, f"task.smoothing_alpha must be in [0, 1), got {cfg.task.smoothing_alpha}"),
        (cfg.task.moment_scale_nm >= 0.0, f"task.moment_scale_nm must be >= 0, got {cfg.task.moment_scale_nm}"),
        (cfg.task.target_max_depth_m >= cfg.reset.target_min_depth_m, f"task.target_max_depth_m ({cfg.task.target_max_depth_m}) is below reset.target_min_depth_m ({cfg.reset.target_min_depth_m})"),
        (0.0 <= cfg.reset.tilt_range_rad < 1.5, f"reset.tilt_range_rad must be in [0, 1.5) rad, got {cfg.reset.tilt_range_rad}"),
        (cfg.reset.ang_vel_range_rad_s >= 0.0, f"reset.ang_vel_range_rad_s must be >= 0, got {cfg.reset.ang_vel_range_rad_s}"),
        (cfg.termination.min_height_m < cfg.reset.spawn_height_m < cfg.termination.max_height_m, "reset.spawn_height_m must lie between the termination heights"),
        (cfg.reward.center_scale > 0.0 and cfg.reward.depth_scale_m > 0.0, "reward.center_scale and reward.depth_scale_m must be positive"),
        *conditions_checks(cfg.conditions),
        *realism_checks(cfg.vehicle, cfg.timing, cfg.sensors, cfg.air),
        *randomization_checks(cfg.randomization),
    ]
    for ok, message in checks:
        if not ok:
            raise ConfigError(message)


def _field_types(cls) -> dict:
    return typing.get_type_hints(cls)


def _coerce(value, hint, key: str):
    """Check (and convert a CLI string) `value` for a field annotated `hint`."""
    origin = typing.get_origin(hint)
    if isinstance(value, str) and hint is not str and origin is not typing.Literal:
        try:
            value = json.loads(value)
        except json.JSONDecodeError:
            pass
    if origin is typing.Literal:
        if value not in typing.get_args(hint):
            raise ConfigError(f"{key} must be one of {', '.join(map(str, typing.get_args(hint)))}, got '{value}'")
        return value
    if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None:
            return None
        return _coerce(value, args[0], key)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key} must be a list, got {value!r}")
        args = typing.get_args(hint)
        item = args[0] if args else float
        return tuple(_coerce(v, item, key) for v in value)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key} must be a number, got {value!r}")
        return float(value)
    if hint is str:
        return str(value)
    return value


def flatten_overrides(overrides: dict, prefix: str = "") -> dict:
    """Nested override dicts as dotted keys: `{"ppo": {"gamma": 0.9}}` -> `{"ppo.gamma": 0.9}`."""
    out = {}
    for k, v in overrides.items():
        out.update(flatten_overrides(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


def apply_overrides(cfg, overrides: dict):
    """A copy of `cfg` with dotted-key overrides (`{"env.reward.weight_center": 5}`), checked against the
    field types; nested dicts are flattened first. Unknown fields are refused by name."""
    out = cfg
    for key, value in flatten_overrides(overrides).items():
        node, parts = out, key.split(".")
        for i, name in enumerate(parts):
            if not dataclasses.is_dataclass(node) or name not in {f.name for f in dataclasses.fields(node)}:
                raise ConfigError(f"unknown config field '{key}'")
            if i < len(parts) - 1:
                node = getattr(node, name)
        value = _coerce(value, _field_types(type(node))[parts[-1]], key)
        if dataclasses.is_dataclass(getattr(node, parts[-1])):
            raise ConfigError(f"'{key}' is a group of settings; set one of its fields")
        out = replace(out, **{key: value})
    return out


def from_dict(cls, data: dict):
    """Rebuild a config tree of type `cls` from `to_dict` output (unknown keys refused)."""
    return apply_overrides(cls(), data)
