"""What the study is: its settings, its training runs and evaluations, where each one's output goes.

Jobs, each with one output whose presence marks it done (so a rerun skips it, and a kill loses at
most the job in progress; a killed training run resumes from its last checkpoint):

    train   runs/<curriculum>-<obs>-s<seed>/            Direct/Visual/Dynamics/Joint (full obs) and
                                                       Direct with no_depth/no_proprio/state_only
    eval    evals/<agent>__<condition>.json            every policy on the hard static setting; Direct
                                                       and Visual policies and both classical
                                                       controllers also under motion, noise, focal scale

A learned method's runs are its training seeds (one evaluation run of `episodes` episodes each); a
classical controller's runs are evaluation seeds (SPEC 4).
"""

from __future__ import annotations

import dataclasses
import pathlib
import threading
import time

from newton_servo.config import REPO_ROOT, ConditionsConfig

CURRICULA = ("direct", "visual", "dynamics", "joint")
ABLATIONS = ("full", "no_depth", "no_proprio", "state_only")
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
SHIFT_METHODS = ("direct", "visual")
"""Learned methods evaluated beyond the static setting (SPEC 7.3-7.5)."""
FOCAL_CONDITIONS = ("focal0.8", "focal1.2")
"""The intrinsics study also evaluates Direct PPO with No Depth, as the paper's table does."""
POLICY_EVAL_SEED = 1000
CLASSICAL_EVAL_SEED = 2000
"""Evaluation seeds, apart from training's (0-4) and from the classical gains' tuning episodes (reset seeds below
100,003): an evaluation from seed s resets its run r with seed 100,003 (s + r)."""
BESIDE_TRAINING = "classical controllers, during training"
"""The label of the evaluation part that runs while the training subprocesses do."""


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    out: str = str(REPO_ROOT / "results")
    seeds: int = 5
    budget_env_steps: int = 4_000_000
    num_envs: int = 1024
    device: str = "cpu"
    episodes: int = 200
    jobs: int = 1
    """Training runs at once (several fit on one GPU; on a CPU keep 1)."""
    gpus: int = 1
    """GPUs of this host to spread the training runs over (run i on cuda:i mod gpus)."""
    stop_after_s: float | None = None
    """Start no training run or evaluation after this many seconds [s] (those running finish), so a study
    can be done in parts that each fit a time slot; None: run to the end."""


def run_name(curriculum: str, obs: str, seed: int) -> str:
    return f"{curriculum}-{obs}-s{seed}"


def saved_seeds(runs: pathlib.Path) -> int:
    """How many seeds of Direct PPO (full observation) have a run in the `runs` folder: seeds 0, 1, ... up to the
    first one missing."""
    seeds = 0
    while (runs / run_name("direct", "full", seeds) / "config.json").is_file():
        seeds += 1
    return seeds


def training_jobs(cfg: StudyConfig) -> list[tuple[str, str, int]]:
    jobs = [(c, "full", s) for c in CURRICULA for s in range(cfg.seeds)]
    jobs += [("direct", o, s) for o in ABLATIONS[1:] for s in range(cfg.seeds)]
    return jobs


def eval_jobs(cfg: StudyConfig) -> list[tuple[str, str]]:
    """(agent, condition) pairs; agents are run names or classical controllers."""
    jobs = [(run_name(c, "full", s), "static") for c in CURRICULA for s in range(cfg.seeds)]
    jobs += [(run_name("direct", o, s), "static") for o in ABLATIONS[1:] for s in range(cfg.seeds)]
    for cond in CONDITIONS:
        if cond != "static":
            jobs += [(run_name(m, "full", s), cond) for m in SHIFT_METHODS for s in range(cfg.seeds)]
        if cond in FOCAL_CONDITIONS:
            jobs += [(run_name("direct", "no_depth", s), cond) for s in range(cfg.seeds)]
        jobs += [(k, cond) for k in ("classical2d", "classical3d")]
    return jobs


def eval_path(cfg: StudyConfig, agent: str, cond: str) -> pathlib.Path:
    return pathlib.Path(cfg.out) / "evals" / f"{agent}__{cond}.json"


def eval_runs_and_seed(cfg: StudyConfig, classical: bool) -> tuple[int, int]:
    """A classical controller is evaluated over `seeds` runs from seed CLASSICAL_EVAL_SEED; a policy over one
    run from POLICY_EVAL_SEED (its runs are its training seeds)."""
    return (cfg.seeds, CLASSICAL_EVAL_SEED) if classical else (1, POLICY_EVAL_SEED)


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
