"""The realism study (issue 26): which flight-realism factor breaks the ideal-trained policy first, and does training
with the Crazyflie preset buy it back without losing ideal performance. Its settings, conditions, agents and jobs,
as pure functions (what exists for given seeds and sweeps); `realism_run` does the work, `realism_report` the outputs.

    train   <out>/train_<preset>/runs/visual-full-s<seed>/   Visual PPO (full obs) trained ideal and with the preset
    tune    <out>/retuned_gains.json                         each controller's gains retuned by CEM under the preset
    eval    <out>/evals/<agent>__<condition>.json            every agent under every condition, hard static

Conditions: `ideal` (SPEC 3), `crazyflie` (the preset), and single-factor sweeps from ideal (`FACTORS`). Agents:
Visual PPO trained ideal and trained with the preset (one evaluation run per training seed k, on episode set
EPISODE_SET_SEED + k), and Classical 2D / 3D with the frozen gains and with the retuned ones (`seeds` runs, run k on
episode set k), so that every agent meets the same episodes in every condition.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib

from newton_servo.config import CPU_NUM_ENVS, REPO_ROOT
from newton_servo.config.presets import PRESETS
from newton_servo.control.agents import DEFAULT_GAINS
from newton_servo.control.controllers import CONTROLLERS
from newton_servo.runio import RunError
from newton_servo.study.cluster import RayConfig
from newton_servo.study.jobs import VISUAL, EvalJob, Method, RunId, StudyConfig, eval_runs_and_seed

GPU_SEEDS, GPU_BUDGET_ENV_STEPS = 5, 40_000_000
"""The study's size on a GPU: the paper study's seeds and GPU budget (`cli.reproduce.GPU_BUDGET`)."""
CPU_SEEDS, CPU_BUDGET_ENV_STEPS = 3, 4_000_000
"""Its size on a CPU (with CPU_NUM_ENVS environments): fewer seeds at the CPU study's budget, said so in the report."""
TRAININGS = ("ideal", "crazyflie")
"""The presets Visual PPO is trained with; also the two preset conditions every agent meets."""
PRESET = "crazyflie"
WIND_DRAG_N_S_M = float(PRESETS[PRESET]["air.drag_linear_n_s_m"])
"""The wind sweep's linear drag [N s/m] (the preset's): wind acts on the vehicle only through drag."""


@dataclasses.dataclass(frozen=True)
class Factor:
    """One single-factor sweep from the ideal condition."""

    name: str
    title: str
    """Its axis label, with the unit."""
    values: tuple[float, ...]
    origin: float
    """Where the ideal vehicle sits on this axis (no latency, no lag, no wind, the nominal mass)."""
    ideal_is_a_value: bool
    """Whether the value `origin` is exactly the ideal condition (then it is evaluated once, as `ideal`)."""
    ideal_on_axis: bool
    """Whether the ideal condition is drawn at `origin` in the sweep's figure (the ideal actuator as time constant 0;
    not for the wind, whose 0 keeps the drag)."""
    how: str
    """How a value is modelled, for the report."""

    def check(self, value: float) -> None:
        ok = {"cue_latency": value == int(value) and 0 <= value <= 50, "motor_tau": value > 0,
              "wind": value >= 0, "mass": value > 0}[self.name]
        if not (ok and math.isfinite(value)):
            raise RunError(f"--sweeps {self.name}: {value:g} is not a valid value")


FACTORS: dict[str, Factor] = {f.name: f for f in (
    Factor("cue_latency", "cue latency [policy steps of 20 ms]", (0, 1, 2, 3, 4), 0.0, True, True,
           "`timing.cue_latency_steps` = value; everything else ideal"),
    Factor("motor_tau", "motor time constant, rise = fall [s]", (0.02, 0.05, 0.072, 0.1, 0.15), 0.0, False, True,
           "the rotor actuator on (`vehicle.actuator` = rotors: X mixer, per-rotor saturation, first-order motor lag) "
           "with both time constants scaled to the value (`randomization.motor_tau_scale` = (s, s), s = value / the "
           "default scene's time constant, the same for rise and fall); the ideal actuator is drawn at 0"),
    Factor("wind", f"wind speed max [m/s] (linear drag {WIND_DRAG_N_S_M:g} N s/m)", (0, 0.5, 1, 1.5, 2), 0.0, False,
           False, f"linear drag {WIND_DRAG_N_S_M:g} N s/m (the preset's) and a constant horizontal wind per episode of "
           "uniform direction and speed uniform in [0, value] (`air.wind_speed_max_mps`); no gusts; 0 is drag alone"),
    Factor("mass", "true mass / nominal mass (thrust nominal)", (0.8, 0.9, 1.0, 1.1, 1.2), 1.0, True, True,
           "a mass error: the drone's mass in Newton's model x value (`randomization.mass_scale` = (value, value), a "
           "payload), while the thrust per unit of action, so the maximum thrust rho m g, stays nominal, and so does "
           "every agent's hover assumption (the policy's learned one, the controllers' 2 / rho - 1 from the scene): "
           "the true hover action is 2 value / rho - 1 (inertia nominal)"),
)}
DEFAULT_SWEEPS = tuple((f.name, f.values) for f in FACTORS.values())


@dataclasses.dataclass(frozen=True)
class Condition:
    """An environment an agent is evaluated in: a preset, then dotted EnvConfig changes (one factor)."""

    name: str
    preset: str = "ideal"
    env_changes: tuple[tuple[str, object], ...] = ()
    factor: str | None = None
    value: float | None = None


def condition_name(factor: str, value: float) -> str:
    """'cue_latency_2', 'motor_tau_0.05', 'wind_1.5', 'mass_1.1'; the ideal one where the value is it."""
    f = FACTORS[factor]
    return "ideal" if f.ideal_is_a_value and value == f.origin else f"{factor}_{value:g}"


def make_condition(name: str, scene_tau_s: float) -> Condition:
    """The condition called `name` ('ideal', 'crazyflie' or a sweep's `condition_name`), for a default scene whose
    motors' rise and fall time constants are both `scene_tau_s` [s]."""
    if name in TRAININGS:
        return Condition(name, preset=name)
    factor, _, text = name.rpartition("_")
    if factor not in FACTORS:
        raise RunError(f"unknown condition {name!r}")
    v = float(text)
    FACTORS[factor].check(v)
    changes = {
        "cue_latency": {"timing.cue_latency_steps": int(v)},
        "motor_tau": {"vehicle.actuator": "rotors", "randomization.motor_tau_scale": (v / scene_tau_s,) * 2},
        "wind": {"air.drag_linear_n_s_m": WIND_DRAG_N_S_M, "air.wind_speed_max_mps": v},
        "mass": {"randomization.mass_scale": (v, v)},
    }[factor]
    return Condition(name, env_changes=tuple(changes.items()), factor=factor, value=v)


@dataclasses.dataclass(frozen=True)
class Agent:
    """What the study compares: Visual PPO trained under a preset (`controller` None; `variant` the preset), or a
    classical controller with its frozen or retuned gains (`variant` 'frozen' or 'retuned')."""

    controller: str | None
    variant: str

    @property
    def classical(self) -> bool:
        return self.controller is not None

    @property
    def key(self) -> str:
        """'ppo-ideal', 'classical3d-retuned'."""
        return f"{self.controller or 'ppo'}-{self.variant}"

    def name(self, seed: int | None = None) -> str:
        """What its evaluation files are called: 'ppo-crazyflie-s2', 'classical2d-frozen'."""
        return self.key if self.classical else f"{self.key}-s{seed}"

    @property
    def method(self) -> Method:
        return Method(controller=self.controller) if self.classical else VISUAL

    @property
    def title(self) -> str:
        if self.classical:
            return f"Classical {self.controller[-2:].upper()} ({self.variant} gains)"
        return f"Visual PPO (trained {self.variant})"


PPO_IDEAL, PPO_PRESET = Agent(None, "ideal"), Agent(None, PRESET)
AGENTS = (PPO_IDEAL, PPO_PRESET, *(Agent(k, v) for k in CONTROLLERS for v in ("frozen", "retuned")))


@dataclasses.dataclass(frozen=True)
class RealismEval:
    """One evaluation: an agent (a training seed of a learned one) under a condition."""

    agent: Agent
    condition: str
    seed: int | None = None

    @property
    def name(self) -> str:
        return self.agent.name(self.seed)


@dataclasses.dataclass(frozen=True)
class RealismConfig:
    out: str = str(REPO_ROOT / "results" / "realism")
    seeds: int = CPU_SEEDS
    """Training seeds of each PPO agent, and evaluation runs of each classical one."""
    budget_env_steps: int = CPU_BUDGET_ENV_STEPS
    num_envs: int = CPU_NUM_ENVS
    device: str = "cpu"
    episodes: int = 200
    jobs: int = 1
    gpus: int = 1
    stop_after_s: float | None = None
    """Start no training run, tuning or evaluation after this many seconds [s]; None: run to the end."""
    overrides: tuple[tuple[str, object], ...] = ()
    """(dotted TrainConfig field, value) pairs every training run is made with (a recipe)."""
    sweeps: tuple[tuple[str, tuple[float, ...]], ...] = DEFAULT_SWEEPS
    """(factor, values) of each single-factor sweep (`FACTORS`)."""
    gains: str = str(DEFAULT_GAINS)
    """The frozen gains file (and the retuning's start)."""
    tune_population: int = 24
    tune_generations: int = 16
    tune_episodes: int = 48
    """CEM retuning under the preset: candidates per generation, generations, episodes per candidate (by default the
    search the frozen Classical 3D gains were found with: about a minute per controller on 2 CPU cores)."""
    ray: RayConfig | None = None
    """The Ray cluster the training runs and evaluations run on (`StudyConfig.ray`; the retuning runs here)."""

    def __post_init__(self):
        if self.seeds < 1:
            raise RunError("the realism study needs at least one seed")
        for factor, values in self.sweeps:
            if factor not in FACTORS:
                raise RunError(f"--sweeps: unknown factor {factor!r} (the factors: {', '.join(FACTORS)})")
            if not values or len(set(values)) != len(values):
                raise RunError(f"--sweeps {factor}: needs distinct values, got {list(values)}")
            for v in values:
                FACTORS[factor].check(v)


def train_study(cfg: RealismConfig, preset: str) -> StudyConfig:
    """The study-layout folder of the PPO runs trained with `preset`."""
    return StudyConfig(out=str(pathlib.Path(cfg.out) / f"train_{preset}"), seeds=cfg.seeds,
                       budget_env_steps=cfg.budget_env_steps, num_envs=cfg.num_envs, device=cfg.device,
                       episodes=cfg.episodes, jobs=cfg.jobs, gpus=cfg.gpus, overrides=cfg.overrides, realism=preset,
                       ray=cfg.ray)


def training_runs(cfg: RealismConfig) -> dict[str, list[RunId]]:
    """The Visual PPO runs of each training preset."""
    return {p: [VISUAL.run(s) for s in range(cfg.seeds)] for p in TRAININGS}


def sweep_points(cfg: RealismConfig, factor: str) -> list[tuple[float, str]]:
    """(value, condition) of each point of a factor's sweep, in the order given (none where it is not swept)."""
    return [(v, condition_name(factor, v)) for f, values in cfg.sweeps if f == factor for v in values]


def conditions(cfg: RealismConfig) -> list[str]:
    """Every condition of the study, once each: the two presets, then each sweep's (the ideal one shared)."""
    out = list(TRAININGS)
    for factor, _ in cfg.sweeps:
        out += [c for _, c in sweep_points(cfg, factor) if c not in out]
    return out


def eval_jobs(cfg: RealismConfig) -> list[RealismEval]:
    """Every evaluation, condition by condition (one environment each)."""
    return [RealismEval(a, c, s) for c in conditions(cfg) for a in AGENTS
            for s in ([None] if a.classical else range(cfg.seeds))]


def runs_and_seed(cfg: RealismConfig, job: RealismEval) -> tuple[int, int]:
    """(runs, seed) of an evaluation, as the paper's study makes them (`jobs.eval_runs_and_seed`)."""
    return eval_runs_and_seed(StudyConfig(seeds=cfg.seeds), EvalJob(job.agent.method, job.condition, job.seed))


def eval_path(cfg: RealismConfig, job: RealismEval) -> pathlib.Path:
    return pathlib.Path(cfg.out) / "evals" / f"{job.name}__{job.condition}.json"


def gains_path(cfg: RealismConfig) -> pathlib.Path:
    """The retuned gains of both controllers (`load_gains(kind, path)` reads them, as `evaluate.py --gains` does)."""
    return pathlib.Path(cfg.out) / "retuned_gains.json"


def sweeps_path(cfg: RealismConfig) -> pathlib.Path:
    """The sweeps the study was last run with (what `--report-only` reports)."""
    return pathlib.Path(cfg.out) / "sweeps.json"
