"""The re-acquisition study (issue 27): do memory, recurrence or pixels re-acquire a lost target, and does `nearest`
keep the lock through a same-colour decoy? Its agents, conditions and jobs, the training (the study driver's), the
evaluations (resumable, one file each) and the outputs (`reacquisition_report`).

    train   <out>/train_<agent>/runs/visual-<obs>-s<seed>/   each learned agent, Visual curriculum
    scenes  <out>/scenes/<name>.usda                         the decoy and clutter scenes (authored from fixed seeds)
    eval    <out>/evals/<agent>-s<seed>__<condition>.json     every agent under every condition, hard static task

Agents: Visual PPO with the 12-D observation trained as the paper's (no loss events); the memory observation and a
GRU policy, both trained with loss events (`LOSS_EVENTS`); a CNN on the 64 x 48 mask and, beside it, the 12-D policy
at the CNN's (smaller) budget; Classical 2D and 3D with the search on loss. Policy seed k and controller run k meet
episode set EPISODE_SET + k in every condition.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time

from newton_servo.config import CPU_NUM_ENVS, REPO_ROOT, ConditionsConfig, EnvConfig, SceneConfig, from_dict, replace
from newton_servo.control.agents import PolicyAgent, make_classical
from newton_servo.control.controllers import SearchConfig
from newton_servo.devices import machine_name
from newton_servo.evaluation.protocol import EvalConfig, evaluate_agent
from newton_servo.rl.selection import run_policy
from newton_servo.runio import RunError, atomic_write_json
from newton_servo.sim.distractors import DistractorSpec, make_clutter
from newton_servo.sim.scene import SceneSpec, author_scene
from newton_servo.study.cluster import RayConfig
from newton_servo.study.driver import Part, drive
from newton_servo.study.jobs import Deadline, RunId, StudyConfig, log, run_dir

LOSS_EVENTS = (("env.conditions.motion", "jump"), ("env.conditions.jump_prob", 0.5),
               ("env.conditions.occlusion_s", 1.0), ("env.conditions.occlusion_prob", 0.5))
"""Training with loss events: half the episodes have a jump out of view, half (independently) a 1 s occlusion."""
EPISODE_SET = 1000
"""Run k of every agent meets episode set EPISODE_SET + k."""


@dataclasses.dataclass(frozen=True)
class Agent:
    name: str
    title: str
    obs: str = "full"
    overrides: tuple[tuple[str, object], ...] = ()
    small_budget: bool = False
    """Trained at the study's `cnn_budget_env_steps` (the CNN and its 12-D reference), not `budget_env_steps`."""
    controller: str | None = None


AGENTS = (
    Agent("visual12", "Visual PPO 12-D"),
    Agent("memory", "Visual PPO memory (17-D), loss events", "memory", LOSS_EVENTS),
    Agent("gru", "Visual PPO GRU (12-D), loss events", "full", LOSS_EVENTS + (("ppo.rnn_type", "gru"),)),
    Agent("cnn", "Visual PPO CNN on the mask", "mask", small_budget=True),
    Agent("visual12_small", "Visual PPO 12-D at the CNN's budget", small_budget=True),
    Agent("classical2d", "Classical 2D + search", controller="classical2d"),
    Agent("classical3d", "Classical 3D + search", controller="classical3d"),
)
AGENT = {a.name: a for a in AGENTS}

DECOY = DistractorSpec(name="decoy", shape="sphere", size_m=0.25, position_m=(3.8, -0.8, 1.5), color=(1.0, 0.0, 0.0),
                       motion="lateral", motion_freq_hz=0.1, amplitude_m=1.2)
"""A same-colour sphere 0.8 m behind the target that crosses behind it (a lateral path of +-1.2 m from 0.8 m to its
side, 0.1 Hz) in every episode."""
SCENES = {"decoy": (DECOY,), "clutter5": tuple(make_clutter(5, 5, (1.0, 0.0, 0.0))),
          "clutter20": tuple(make_clutter(20, 20, (1.0, 0.0, 0.0)))}
"""The study's scenes beside the default one (the default target is red)."""


@dataclasses.dataclass(frozen=True)
class Condition:
    name: str
    title: str
    conditions: ConditionsConfig = ConditionsConfig()
    scene: str | None = None
    blob: str = "merged"


CONDITIONS = (
    Condition("static", "static (nominal)"),
    Condition("occlusion0.5", "occlusion 0.5 s", ConditionsConfig(occlusion_s=0.5)),
    Condition("occlusion1", "occlusion 1 s", ConditionsConfig(occlusion_s=1.0)),
    Condition("occlusion2", "occlusion 2 s", ConditionsConfig(occlusion_s=2.0)),
    Condition("jump", "jump out of view", ConditionsConfig(motion="jump")),
    Condition("evasive", "evasive target", ConditionsConfig(motion="evasive")),
    Condition("decoy_merged", "decoy crossing, merged", scene="decoy"),
    Condition("decoy_nearest", "decoy crossing, nearest", scene="decoy", blob="nearest"),
    Condition("clutter5", "clutter of 5", scene="clutter5"),
    Condition("clutter20", "clutter of 20", scene="clutter20"),
)
CONDITION = {c.name: c for c in CONDITIONS}


@dataclasses.dataclass(frozen=True)
class ReacquisitionConfig:
    out: str = str(REPO_ROOT / "results" / "reacquisition")
    seeds: int = 3
    budget_env_steps: int = 4_000_000
    """The 12-D, memory and GRU policies' budget (the CPU study's)."""
    cnn_budget_env_steps: int = 250_000
    """The CNN's and its 12-D reference's (smaller on a CPU: every step renders the whole frame, and the update
    convolves every image)."""
    num_envs: int = CPU_NUM_ENVS
    cnn_num_envs: int = 256
    """The environments of the CNN's and its 12-D reference's runs."""
    device: str = "cpu"
    episodes: int = 100
    jobs: int = 2
    stop_after_s: float | None = None
    ray: RayConfig | None = None
    """The Ray cluster the training runs and evaluations run on (`StudyConfig.ray`); not recorded in study.json."""


def train_cfg(cfg: ReacquisitionConfig, agent: Agent) -> StudyConfig:
    return StudyConfig(out=str(pathlib.Path(cfg.out) / f"train_{agent.name}"), seeds=cfg.seeds,
                       budget_env_steps=cfg.cnn_budget_env_steps if agent.small_budget else cfg.budget_env_steps,
                       num_envs=cfg.cnn_num_envs if agent.small_budget else cfg.num_envs, device=cfg.device, episodes=cfg.episodes, jobs=cfg.jobs,
                       overrides=agent.overrides, stop_after_s=cfg.stop_after_s, ray=cfg.ray)


def agent_run(cfg: ReacquisitionConfig, agent: Agent, seed: int) -> pathlib.Path:
    return run_dir(train_cfg(cfg, agent), RunId("visual", agent.obs, seed))


def eval_path(cfg: ReacquisitionConfig, agent: str, seed: int, condition: str) -> pathlib.Path:
    return pathlib.Path(cfg.out) / "evals" / f"{agent}-s{seed}__{condition}.json"


def scene_path(cfg: ReacquisitionConfig, name: str) -> pathlib.Path:
    return pathlib.Path(cfg.out) / "scenes" / f"{name}.usda"


def write_scenes(cfg: ReacquisitionConfig) -> None:
    for name, distractors in SCENES.items():
        path = scene_path(cfg, name)
        if not path.is_file():
            author_scene(SceneSpec(distractors=distractors), path)


def agent_env(cfg: ReacquisitionConfig, agent: Agent, seed: int):
    """(the environment config an agent is evaluated in, make_agent)."""
    if agent.controller:
        search = SearchConfig()
        return EnvConfig(device=cfg.device), lambda env: make_classical(agent.controller, env, search=search)
    folder = agent_run(cfg, agent, seed)
    checkpoint = run_policy(folder)
    if checkpoint is None:
        raise RunError(f"{folder} holds no checkpoint")
    policy = PolicyAgent(checkpoint, cfg.device)
    env_cfg = from_dict(EnvConfig, policy.meta["train"]["env"])
    env_cfg = dataclasses.replace(env_cfg, scene=env_cfg.scene.located(folder), device=cfg.device)
    return env_cfg, lambda env: policy


def evaluate_one(cfg: ReacquisitionConfig, agent: Agent, seed: int, cond: Condition) -> dict:
    env_cfg, make = agent_env(cfg, agent, seed)
    env_cfg = replace(env_cfg, **{"perception.blob": cond.blob})
    if cond.scene:
        env_cfg = dataclasses.replace(env_cfg, scene=SceneConfig(usd_path=str(scene_path(cfg, cond.scene))))
    ecfg = EvalConfig(episodes=cfg.episodes, runs=1, seed=EPISODE_SET + seed, conditions=cond.conditions)
    result = evaluate_agent(make, env_cfg, ecfg, label=agent.name, progress=False)
    result["config"]["condition"] = cond.name
    result["config"]["env"]["scene"]["usd_path"] = cond.scene or "default"  # no machine path in the record
    return result


def run_evaluations(cfg: ReacquisitionConfig, deadline_s: float | None, quiet: bool) -> int:
    """Every missing evaluation (until `deadline_s` of wall-clock); how many are left."""
    write_scenes(cfg)
    todo = [(agent, seed, cond) for agent in AGENTS for seed in range(cfg.seeds) for cond in CONDITIONS
            if not eval_path(cfg, agent.name, seed, cond.name).is_file()]
    if cfg.ray is not None:
        return _run_on_cluster(cfg, todo, Deadline.after(deadline_s), quiet)
    t0, left = time.time(), 0
    for agent, seed, cond in todo:
        if deadline_s is not None and time.time() - t0 > deadline_s:
            left += 1
            continue
        t = time.time()
        result = evaluate_one(cfg, agent, seed, cond)
        atomic_write_json(eval_path(cfg, agent.name, seed, cond.name), result)
        if not quiet:
            _log_eval(f"{agent.name}-s{seed} {cond.name}", result, time.time() - t)
    return left


def _log_eval(what: str, result: dict, wall_s: float) -> None:
    m = result["metrics"]
    log(f"{what}: success {m['success']['mean']:.3f}, re-acquired {m['reacquire_rate']['mean']:.3f}, lock "
        f"{m['lock']['mean']:.3f} [{wall_s:.0f} s]")


def _run_on_cluster(cfg: ReacquisitionConfig, todo: list, deadline: Deadline, quiet: bool) -> int:
    """`run_evaluations` as Ray tasks, each sent its policy's files and its scene; how many are left."""
    from newton_servo.study import cluster  # noqa: PLC0415 (imports Ray)

    def files(agent: Agent, seed: int, cond: Condition) -> tuple:
        policy = [] if agent.controller else cluster.policy_files(agent_run(cfg, agent, seed))
        return tuple(policy + ([scene_path(cfg, cond.scene)] if cond.scene else []))

    remote = [cluster.RemoteEval(eval_path(cfg, a.name, s, c.name), evaluate_one, cfg, (a, s, c), (a, s, c),
                                 files(a, s, c)) for a, s, c in todo]

    def logged(job: tuple, result: dict) -> None:
        if not quiet:
            agent, seed, cond = job
            _log_eval(f"{agent.name}-s{seed} {cond.name}", result, result.get("wall_s", float("nan")))

    return cluster.remote_evaluations(cfg.ray, cfg.device, remote, logged, deadline)


def run_study(cfg: ReacquisitionConfig, quiet: bool = False) -> int:
    """Train what is missing, evaluate what is missing, write the outputs; the work left (0 when done)."""
    from newton_servo.study.reacquisition_report import write_outputs  # noqa: PLC0415 (defers matplotlib)

    pathlib.Path(cfg.out).mkdir(parents=True, exist_ok=True)
    record = dataclasses.asdict(dataclasses.replace(cfg, out=pathlib.Path(cfg.out).name, stop_after_s=None))
    record.pop("ray")  # where it ran is not what it is
    atomic_write_json(pathlib.Path(cfg.out) / "study.json", {**record, "machine": machine_name(cfg.device)})
    parts = [Part(train_cfg(cfg, a), [RunId("visual", a.obs, s) for s in range(cfg.seeds)], [], label=f"{a.name}: ")
             for a in AGENTS if a.controller is None]
    t0 = time.time()
    left = drive(parts, cfg.stop_after_s, quiet)
    if left.train:
        return left.train
    remaining = None if cfg.stop_after_s is None else max(0.0, cfg.stop_after_s - (time.time() - t0))
    evals_left = run_evaluations(cfg, remaining, quiet)
    if evals_left:
        log(f"stopped with {evals_left} evaluations left")
        return evals_left
    write_outputs(cfg)
    return 0


def saved_config(out: str) -> ReacquisitionConfig:
    path = pathlib.Path(out) / "study.json"
    if not path.is_file():
        raise RunError(f"{out}: no study.json (run the study first)")
    data = {k: v for k, v in json.loads(path.read_text()).items() if k != "machine"}
    return dataclasses.replace(ReacquisitionConfig(**data), out=str(out))
