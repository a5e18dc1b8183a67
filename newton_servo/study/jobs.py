"""What the study and the budget sweep are: their settings, the study's methods, training runs and evaluations, and
where each one's output goes.

Jobs, each with one output whose presence marks it done (so a rerun skips it, and a kill loses at
most the job in progress; a killed training run resumes from its last checkpoint):

    train   runs/<curriculum>-<obs>-s<seed>/            Direct/Visual/Dynamics/Joint (full obs) and
                                                       Direct with no_depth/no_proprio/state_only
    eval    evals/<agent>__<condition>.json            every policy on the hard static setting; Direct
                                                       and Visual policies and both classical
                                                       controllers also under motion, noise, focal scale

A learned method's runs are its training seeds (one evaluation run of `episodes` episodes each); a
classical controller's runs are evaluation seeds (SPEC 4). Run k of every method meets the same episode set k
(EPISODE_SET_SEED), so that the methods compare run by run.
"""

from __future__ import annotations

import dataclasses
import pathlib
import threading
import time

from newton_servo.config import CPU_NUM_ENVS, REPO_ROOT, ConditionsConfig, CurriculumKind, ObsVariant, choices
from newton_servo.control.controllers import CONTROLLERS
from newton_servo.rl.train_config import PPOConfig
from newton_servo.runio import RunError
from newton_servo.study.cluster import RayConfig

CURRICULA = choices(CurriculumKind)
OBS_TITLES = {"full": "Full", "no_depth": "No Depth", "no_proprio": "No Proprioception", "state_only": "State Only"}
ABLATIONS = tuple(v for v in choices(ObsVariant) if v in OBS_TITLES)
"""The paper's observation ablation (SPEC 3's four variants; issue 27's `memory` is not one of them)."""
CONDITIONS: dict[str, ConditionsConfig] = {
    "static": ConditionsConfig(),
    "lateral": ConditionsConfig(motion="lateral"),
    "helix": ConditionsConfig(motion="helix"),
    "action": ConditionsConfig(action_noise_std=0.2),
    "visual": ConditionsConfig(cue_noise_std=0.2),
    "dropout": ConditionsConfig(cue_dropout_prob=0.2),
    "focal0.8": ConditionsConfig(focal_scale=0.8),
    "focal1.2": ConditionsConfig(focal_scale=1.2),
}
FOCAL_CONDITIONS = ("focal0.8", "focal1.2")
EPISODE_SET_SEED = 1000
"""Episode set k of the study is evaluation seed EPISODE_SET_SEED + k, and run k of every method meets it: a learned
method's training seed k, a classical controller's run k (`eval_runs_and_seed`), so that methods compare run by run on
the same initial conditions. An evaluation from seed s resets its run r with seeds 100,003 (s + r) + chunk (below
10^9 while s + r < 10,000): apart from the training seeds (0-4 in the study; the recipe search's are below 1000)
and far from the classical gains' tuning episodes (newton_servo.control, reset seeds above 10^9)."""
LEGACY_EVAL_SEEDS = (1000, 2000)
"""The evaluation seeds of studies made before the pairing: every learned seed from 1000 (the same episodes for all),
the classical runs from 2000. Their files are still accepted (so that an older study reports and resumes); their
tests are then unpaired (`stats.paired_runs`)."""
BESIDE_TRAINING = "classical controllers, during training"
"""The label of the evaluation part that runs while the training subprocesses do."""


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    out: str = str(REPO_ROOT / "results")
    seeds: int = 5
    budget_env_steps: int = 4_000_000
    num_envs: int = CPU_NUM_ENVS
    device: str = "cpu"
    episodes: int = 200
    jobs: int = 1
    """Training runs at once (several fit on one GPU; on a CPU keep 1)."""
    gpus: int = 1
    """GPUs of this host to spread the training runs over (run i on cuda:i mod gpus)."""
    stop_after_s: float | None = None
    """Start no training run or evaluation after this many seconds [s] (those running finish), so a study
    can be done in parts that each fit a time slot; None: run to the end."""
    overrides: tuple[tuple[str, object], ...] = ()
    """(dotted TrainConfig field, value) pairs every training run of the study is made with (a recipe)."""
    policy_runs: int = 1
    """Evaluation runs of a learned policy (episode sets from EPISODE_SET_SEED + seed x policy_runs on); its spread over
    the study is its seeds'."""
    realism: str = "ideal"
    """The flight-realism preset every training run of the study is made with (`newton_servo.config.presets`)."""
    ray: RayConfig | None = None
    """The Ray cluster the training runs and evaluations run on as tasks (`newton_servo.study.cluster`); None: this
    machine, as `jobs` and `gpus` say."""


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """Direct PPO's budget sweep (SPEC 5): each budget a study-layout folder of its own (`budget_study`)."""

    out: str = str(REPO_ROOT / "results" / "budget_sweep")
    budgets: tuple[int, ...] = (1_000_000, 2_000_000, 4_000_000, 8_000_000)
    """Training budgets [env-steps], each trained for every seed."""
    seeds: int = 5
    num_envs: int = CPU_NUM_ENVS
    device: str = "cpu"
    episodes: int = 200
    """Episodes of each policy's evaluation on the hard static setting (the study's protocol)."""
    jobs: int = 1
    """Training runs at once (several fit on one GPU; on a CPU keep 1)."""
    stop_after_s: float | None = None
    """Start no training run or evaluation after this many seconds [s]; None: run to the end."""
    overrides: tuple[tuple[str, object], ...] = ()
    """(dotted TrainConfig field, value) pairs every run is made with (a recipe)."""
    ray: RayConfig | None = None
    """The Ray cluster the runs and evaluations run on (`StudyConfig.ray`)."""

    def __post_init__(self):
        if not self.budgets or len(set(self.budgets)) != len(self.budgets):
            raise RunError(f"the sweep needs distinct budgets, got {list(self.budgets)}")
        smallest = self.num_envs * PPOConfig().num_steps_per_env
        if min(self.budgets) < smallest:
            raise RunError(f"budget {min(self.budgets):,} env-steps is less than one PPO iteration at "
                           f"{self.num_envs:,} environments ({smallest:,} env-steps)")
        if self.seeds < 2:
            raise RunError("the sweep compares budgets over seeds: it needs at least 2 seeds")


BASELINE = "baseline"
_OLD = {"init_at_random_ep_len": False, "ppo.entropy_coef": 0.0}
_RANDOM_START = {"init_at_random_ep_len": True, "ppo.entropy_coef": 0.0}
CANDIDATES: dict[str, dict] = {
    BASELINE: _OLD,  # the recipe of the committed study (results/, 2026-12-15): SPEC 5's PPO as IsaacLab's quadcopter
    "random_start": _RANDOM_START,
    "random_start_entropy": {"init_at_random_ep_len": True, "ppo.entropy_coef": 0.005},  # the recipe (round 1)
    "random_start_obs_norm": {**_RANDOM_START, "ppo.obs_normalization": True},
    "random_start_ramp40": {**_RANDOM_START, "curriculum.ramp_fraction": 0.4},
    "random_start_kl005": {**_RANDOM_START, "ppo.desired_kl": 0.005},
    # the second round, around the first round's winner
    "random_start_entropy01": {"init_at_random_ep_len": True, "ppo.entropy_coef": 0.01},  # round 2's pick
    "random_start_entropy_anneal30": {"init_at_random_ep_len": True, "ppo.entropy_coef": 0.005,
                                      "ppo.entropy_anneal_fraction": 0.3},  # round 3's candidate: no bonus at the end
    "random_start_entropy_ramp40": {"init_at_random_ep_len": True, "ppo.entropy_coef": 0.005,
                                    "curriculum.ramp_fraction": 0.4},
    # the fifth round: the same training, the policy chosen on the hard end by the training curves (rl.selection)
    "random_start_entropy_best": {"init_at_random_ep_len": True, "ppo.entropy_coef": 0.005,
                                  "policy_selection": "best"},
    "random_start_entropy_anneal30_best": {"init_at_random_ep_len": True, "ppo.entropy_coef": 0.005,
                                           "ppo.entropy_anneal_fraction": 0.3, "policy_selection": "best"},
}
"""The stated grid: the TrainConfig fields each candidate recipe sets (every field the grid moves, so that a
candidate does not depend on the defaults), the same for every curriculum."""
FIRST_ROUND = (BASELINE, "random_start", "random_start_entropy", "random_start_obs_norm", "random_start_ramp40",
               "random_start_kl005")
SECOND_ROUND = ("random_start_entropy", "random_start_entropy01", "random_start_entropy_ramp40")
"""The first round's winner and two variants of it, searched on the same seeds and validated on fresh ones."""
@dataclasses.dataclass(frozen=True)
class RecipeConfig:
    out: str = str(REPO_ROOT / "results" / "recipe")
    candidates: tuple[str, ...] = FIRST_ROUND
    search_seeds: tuple[int, ...] = (0, 1, 2)
    heldout_seeds: tuple[int, ...] = (100, 101, 102, 103, 104)
    """Never seen by the search."""
    curriculum: str = "visual"
    """The main job's curriculum."""
    budget_env_steps: int = 12_000_000
    num_envs: int = CPU_NUM_ENVS
    device: str = "cpu"
    episodes: int = 200
    runs: int = 5
    """Evaluation runs of each seed's policy (the main job's protocol: 5 x 200 episodes, hard static)."""
    jobs: int = 1
    stop_after_s: float | None = None
    recipe: str | None = None
    """Skip the search: validate this candidate on the held-out seeds."""
    search_only: bool = False
    """Stop after the search (its part of the grid can be searched on one machine, the rest on another)."""
    baseline: bool = True
    """Also train the baseline recipe on the held-out seeds, for comparison."""

    def __post_init__(self):
        unknown = [c for c in self.candidates + ((self.recipe,) if self.recipe else ()) if c not in CANDIDATES]
        if unknown:
            raise RunError(f"unknown recipe {unknown[0]!r} (the grid: {', '.join(CANDIDATES)})")
        if set(self.search_seeds) & set(self.heldout_seeds):
            raise RunError(f"held-out seeds {sorted(set(self.search_seeds) & set(self.heldout_seeds))} are also search "
                           "seeds: they must be apart")
        if not self.heldout_seeds or (self.recipe is None and not self.search_seeds):
            raise RunError("the search needs search seeds and held-out seeds")


BUDGET_DIR = "budget_"
"""A budget's folder in a sweep is `budget_<env-steps>`, in the study's layout."""


def budget_study(cfg: SweepConfig, budget: int) -> StudyConfig:
    """The study-layout folder of one budget: its runs and evaluations."""
    return StudyConfig(out=str(pathlib.Path(cfg.out) / f"{BUDGET_DIR}{budget}"), seeds=cfg.seeds,
                       budget_env_steps=budget, num_envs=cfg.num_envs, device=cfg.device, episodes=cfg.episodes,
                       jobs=cfg.jobs, overrides=cfg.overrides, ray=cfg.ray)


@dataclasses.dataclass(frozen=True)
class RunId:
    """One training run: a curriculum, an observation variant and a seed."""

    curriculum: str
    obs: str
    seed: int

    @property
    def name(self) -> str:
        """Its folder's name: `<curriculum>-<obs>-s<seed>`."""
        return f"{self.curriculum}-{self.obs}-s{self.seed}"


@dataclasses.dataclass(frozen=True)
class Method:
    """A method the study compares: a learned configuration (curriculum, observation) or a classical controller."""

    curriculum: str | None = None
    obs: str = "full"
    controller: str | None = None

    @property
    def classical(self) -> bool:
        return self.controller is not None

    def run(self, seed: int) -> RunId:
        """The training run of a learned method with `seed`."""
        return RunId(self.curriculum, self.obs, seed)

    @property
    def title(self) -> str:
        """'Direct PPO', 'Direct PPO (No Depth)', 'Classical 2D'."""
        if self.classical:
            return f"Classical {self.controller[-2:].upper()}"
        return f"{self.curriculum.title()} PPO" + (f" ({OBS_TITLES[self.obs]})" if self.obs != "full" else "")


DIRECT, VISUAL = Method("direct"), Method("visual")
CLASSICAL_2D, CLASSICAL_3D = (Method(controller=c) for c in CONTROLLERS)
CLASSICAL = (CLASSICAL_2D, CLASSICAL_3D)
LEARNED_METHODS = tuple(Method(c) for c in CURRICULA)
"""The four curricula, each with the full observation."""
ABLATION_METHODS = tuple(Method("direct", o) for o in ABLATIONS)
"""Direct PPO with each observation variant (the first is `DIRECT`)."""
SHIFT_METHODS = (DIRECT, VISUAL)
"""Learned methods evaluated beyond the static setting (SPEC 7.3-7.5)."""
FOCAL_METHODS = (Method("direct", "no_depth"),)
"""The intrinsics study also evaluates Direct PPO with No Depth, as the paper's table does."""


@dataclasses.dataclass(frozen=True)
class EvalJob:
    """One evaluation: a method (a learned one's training seed, or a controller) under a condition."""

    method: Method
    condition: str
    seed: int | None = None
    """The training seed of a learned method's run (None for a controller, whose runs are evaluation seeds)."""

    @property
    def agent(self) -> str:
        """What is evaluated, as the evaluation's file names it: the run's name or the controller's."""
        return self.method.controller if self.method.classical else self.method.run(self.seed).name


def training_jobs(cfg: StudyConfig) -> list[RunId]:
    methods = list(LEARNED_METHODS) + list(ABLATION_METHODS[1:])
    return [m.run(s) for m in methods for s in range(cfg.seeds)]


def eval_jobs(cfg: StudyConfig) -> list[EvalJob]:
    """Every evaluation of the study, in the order it runs them."""
    seeds = range(cfg.seeds)
    jobs = [EvalJob(m, "static", s) for m in LEARNED_METHODS + ABLATION_METHODS[1:] for s in seeds]
    for cond in CONDITIONS:
        if cond != "static":
            jobs += [EvalJob(m, cond, s) for m in SHIFT_METHODS for s in seeds]
        if cond in FOCAL_CONDITIONS:
            jobs += [EvalJob(m, cond, s) for m in FOCAL_METHODS for s in seeds]
        jobs += [EvalJob(m, cond) for m in CLASSICAL]
    return jobs


def static_evals(cfg: StudyConfig, method: Method = DIRECT) -> list[EvalJob]:
    """The hard static evaluation of each seed of a learned method (a budget sweep's evaluations)."""
    return [EvalJob(method, "static", s) for s in range(cfg.seeds)]


def run_dir(cfg: StudyConfig, run: RunId) -> pathlib.Path:
    return pathlib.Path(cfg.out) / "runs" / run.name


def eval_path(cfg: StudyConfig, job: EvalJob) -> pathlib.Path:
    return pathlib.Path(cfg.out) / "evals" / f"{job.agent}__{job.condition}.json"


def eval_runs_and_seed(cfg: StudyConfig, job: EvalJob) -> tuple[int, int]:
    """(runs, seed) of an evaluation: a classical controller over `seeds` runs from EPISODE_SET_SEED (run k meets
    episode set k); the policy of a learned method's training seed k over `policy_runs` runs from EPISODE_SET_SEED +
    k x policy_runs (with one run, the paper's study: episode set k, as classical run k; with several, a block of
    its own, so that the seeds' evaluations share no episodes)."""
    if job.method.classical:
        return cfg.seeds, EPISODE_SET_SEED
    return cfg.policy_runs, EPISODE_SET_SEED + job.seed * cfg.policy_runs


def legacy_runs_and_seed(cfg: StudyConfig, job: EvalJob) -> tuple[int, int]:
    """(runs, seed) of the same evaluation in a study made before the pairing (LEGACY_EVAL_SEEDS)."""
    policy, classical = LEGACY_EVAL_SEEDS
    return (cfg.seeds, classical) if job.method.classical else (cfg.policy_runs, policy)


def episode_sets(runs: int, seed: int, classical: bool) -> list[tuple[int, ...]]:
    """The evaluation seeds behind each per-run value of an evaluation made with `runs` from `seed`: one value per
    run of a classical controller's (its runs are the study's), one value over all its runs of a learned policy's."""
    sets = list(range(seed, seed + runs))
    return [(s,) for s in sets] if classical else [tuple(sets)]


def saved_seeds(cfg: StudyConfig, method: Method = DIRECT) -> int:
    """How many seeds of a learned method have a run in the study folder: seeds 0, 1, ... up to the first missing."""
    seeds = 0
    while (run_dir(cfg, method.run(seeds)) / "config.json").is_file():
        seeds += 1
    return seeds


def log(msg: str) -> None:
    print(f"[study {time.strftime('%H:%M:%S')}] {msg}", flush=True)


@dataclasses.dataclass
class Deadline:
    """When to start no more work: at `at` (time.time()), or once `stop` is set (by SIGTERM, or by a run that came
    back unfinished)."""

    at: float = float("inf")
    stop: threading.Event = dataclasses.field(default_factory=threading.Event)

    @classmethod
    def after(cls, seconds: float | None) -> Deadline:
        """`seconds` [s] from now; None: never (only a signal stops the work)."""
        return cls(time.time() + seconds if seconds is not None else float("inf"))

    def passed(self) -> bool:
        return self.stop.is_set() or time.time() >= self.at
