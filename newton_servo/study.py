"""The paper's study (SPEC 7) as a resumable set of jobs, then its tables, figure and report.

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
import json
import os
import pathlib
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

from newton_servo.config import REPO_ROOT, ConditionsConfig
from newton_servo.runio import short_revision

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


def training_jobs(cfg: StudyConfig) -> list[tuple[str, str, int]]:
    jobs = [(c, "full", s) for c in CURRICULA for s in range(cfg.seeds)]
    jobs += [("direct", o, s) for o in ABLATIONS[1:] for s in range(cfg.seeds)]
    return jobs


def run_done(run_dir: pathlib.Path) -> bool:
    return (run_dir / "policy.onnx").is_file() and (run_dir / "curves.csv").is_file()


def _log(msg: str) -> None:
    print(f"[study {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def job_device(cfg: StudyConfig, index: int) -> str:
    """The device of the index-th training run: spread over `gpus` CUDA devices, else the study's device."""
    if cfg.device.startswith("cuda") and cfg.gpus > 1:
        return f"cuda:{index % cfg.gpus}"
    return cfg.device


def train_one(cfg: StudyConfig, curriculum: str, obs: str, seed: int, quiet: bool, device: str | None = None,
              deadline: float = float("inf")) -> float | None:
    """Train one run to its budget; its wall-clock [s], or None where `deadline` (time.time()) had passed."""
    run_dir = pathlib.Path(cfg.out) / "runs" / run_name(curriculum, obs, seed)
    if run_done(run_dir):
        return 0.0
    if time.time() >= deadline:
        return None
    cmd = [sys.executable, str(REPO_ROOT / "scripts" / "train.py"), "--curriculum", curriculum, "--obs", obs,
           "--seed", str(seed), "--device", device or cfg.device, "--num-envs", str(cfg.num_envs), "--budget",
           str(cfg.budget_env_steps), "--run-dir", str(run_dir), "--eval-episodes", "0", "--print-every", "25"]
    if (run_dir / "config.json").is_file():
        cmd = [sys.executable, str(REPO_ROOT / "scripts" / "train.py"), "--run-dir", str(run_dir), "--resume",
               "--eval-episodes", "0", "--print-every", "25"]
    t0 = time.time()
    log = run_dir.parent / f"{run_dir.name}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    if cfg.jobs == 1:  # one at a time: in this process, with its output in the run's log
        import contextlib  # noqa: PLC0415

        from newton_servo.cli_train import main as train_main  # noqa: PLC0415

        with open(log, "a") as f, contextlib.redirect_stdout(f):
            train_main(cmd[2:])
    else:  # several at once (on one GPU): one process each
        with open(log, "a") as f:
            r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=REPO_ROOT,
                               env={**os.environ, "PYTHONUNBUFFERED": "1"})
        if r.returncode != 0:
            raise RuntimeError(f"training {run_dir.name} failed (exit {r.returncode}); see {log}")
    wall = time.time() - t0
    if not quiet:
        _log(f"trained {run_dir.name} in {wall:.0f} s")
    return wall


def eval_jobs(cfg: StudyConfig) -> list[tuple[str, str]]:
    """(agent, condition) pairs; agents are run names or classical controllers."""
    jobs = [(run_name(c, "full", s), "static") for c in CURRICULA for s in range(cfg.seeds)]
    jobs += [(run_name("direct", o, s), "static") for o in ABLATIONS[1:] for s in range(cfg.seeds)]
    for cond in CONDITIONS:
        if cond != "static":
            jobs += [(run_name(m, "full", s), cond) for m in SHIFT_METHODS for s in range(cfg.seeds)]
        jobs += [(k, cond) for k in ("classical2d", "classical3d")]
    return jobs


def eval_path(cfg: StudyConfig, agent: str, cond: str) -> pathlib.Path:
    return pathlib.Path(cfg.out) / "evals" / f"{agent}__{cond}.json"


def run_evaluations(cfg: StudyConfig, quiet: bool = False, deadline: float = float("inf"),
                    classical_only: bool = False) -> tuple[float, int, int]:
    """Every evaluation not yet on disk (of the classical controllers only, with `classical_only`), none
    started after `deadline`; one environment per observation variant is reused across agents.
    Returns (wall-clock [s], evaluations done, evaluations left)."""
    from newton_servo.agents import CLASSICAL, PolicyAgent, make_classical  # noqa: PLC0415
    from newton_servo.config import EnvConfig  # noqa: PLC0415
    from newton_servo.evaluate import EvalConfig, evaluate_agent  # noqa: PLC0415
    from newton_servo.runio import atomic_write_json, list_checkpoints  # noqa: PLC0415

    t0 = time.time()
    todo = [(a, c) for a, c in eval_jobs(cfg)
            if not eval_path(cfg, a, c).is_file() and (a in CLASSICAL or not classical_only)]
    envs: dict = {}
    for i, (agent, cond) in enumerate(todo):
        if time.time() >= deadline:
            return time.time() - t0, i, len(todo) - i
        classical = agent in CLASSICAL
        obs = "full" if classical else agent.split("-")[1]
        ecfg = EvalConfig(episodes=cfg.episodes, runs=cfg.seeds if classical else 1,
                          seed=0 if classical else 1000, conditions=CONDITIONS[cond])
        env_cfg = EnvConfig(device=cfg.device, obs=obs)
        if classical:
            make = lambda env, k=agent: make_classical(k, env)  # noqa: E731
        else:
            ckpt = list_checkpoints(pathlib.Path(cfg.out) / "runs" / agent)[0][1]
            policy = PolicyAgent(ckpt, cfg.device)
            make = lambda env, p=policy: p  # noqa: E731
        if obs not in envs:  # one environment per observation variant, reused across agents and conditions
            envs[obs] = _eval_env(env_cfg, ecfg)
        res = evaluate_agent(make, env_cfg, ecfg, label=agent, progress=False, env=envs[obs])
        res["condition"] = cond
        atomic_write_json(eval_path(cfg, agent, cond), res)
        if not quiet:
            m = res["metrics"]
            _log(f"eval {i + 1}/{len(todo)} {agent} [{cond}]: reward {m['reward']['mean']:.2f}, "
                 f"success {m['success']['mean']:.3f}, survival {m['survival']['mean']:.3f}")
    return time.time() - t0, len(todo), 0


def _eval_env(env_cfg, ecfg):
    """A ServoEnv of the evaluation's batch size (evaluate_agent sets its task and conditions)."""
    from newton_servo.config import TaskParams  # noqa: PLC0415
    from newton_servo.env import ServoEnv  # noqa: PLC0415

    batch = min(ecfg.episodes, ecfg.max_envs)
    return ServoEnv(dataclasses.replace(env_cfg, num_envs=batch, task=TaskParams(), conditions=ecfg.conditions))


def run_study(cfg: StudyConfig, quiet: bool = False) -> dict:
    """Train what is missing, evaluate what is missing, then write the tables, figure and report.

    With `cfg.stop_after_s`, stops starting work at that time and returns {"left": {...}} without the
    outputs, which need every run; the same call again continues where this one stopped."""
    from newton_servo.study_report import write_outputs  # noqa: PLC0415

    out = pathlib.Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    timing_path = out / "timing.json"
    timing = json.loads(timing_path.read_text()) if timing_path.is_file() else {}
    t0 = time.time()
    deadline = t0 + cfg.stop_after_s if cfg.stop_after_s is not None else float("inf")
    jobs = [j for j in training_jobs(cfg) if not run_done(out / "runs" / run_name(*j))]
    _log(f"{len(training_jobs(cfg)) - len(jobs)} of {len(training_jobs(cfg))} training runs already done; "
         f"{len(jobs)} to go ({cfg.jobs} at once, {cfg.budget_env_steps:,} env-steps each, on {cfg.device})")
    walls: list[float | None] = []
    if jobs:
        if cfg.jobs == 1:
            walls = [train_one(cfg, *j, quiet, deadline=deadline) for j in jobs]
        else:  # training runs in subprocesses; meanwhile this process evaluates the classical controllers
            with ThreadPoolExecutor(max_workers=cfg.jobs + 1) as pool:
                side = pool.submit(run_evaluations, cfg, quiet, deadline, True)
                walls = list(pool.map(lambda ij: train_one(cfg, *ij[1], quiet, job_device(cfg, ij[0]), deadline),
                                      enumerate(jobs)))
                _record_eval_part(timing, cfg, side.result(), BESIDE_TRAINING)
        done = [w for w in walls if w is not None]
        if done:
            timing.setdefault("train_parts", []).append(
                {"runs": len(done), "wall_s": time.time() - t0, "per_run_s": done, "jobs": cfg.jobs, **_stamp(cfg)})
    _write_timing(timing_path, timing)
    train_left = sum(w is None for w in walls)
    if not train_left:  # the learned policies can be evaluated only once every run is trained
        _record_eval_part(timing, cfg, run_evaluations(cfg, quiet, deadline))
        _write_timing(timing_path, timing)
    left = {"train": train_left, "eval": sum(not eval_path(cfg, a, c).is_file() for a, c in eval_jobs(cfg))}
    if left["train"] or left["eval"]:
        _log(f"stopped at the time limit: {left['train']} training runs and {left['eval']} evaluations left")
        return {"left": left}
    return write_outputs(cfg, timing)


def _record_eval_part(timing: dict, cfg: StudyConfig, result: tuple[float, int, int], what: str = "") -> None:
    """Add one evaluation part (`run_evaluations`' result) to the timing record, if it evaluated anything."""
    wall_s, done, _ = result
    if done:
        timing.setdefault("eval_parts", []).append(
            {"wall_s": wall_s, "evals": done, **_stamp(cfg), **({"what": what} if what else {})})


def _stamp(cfg: StudyConfig) -> dict:
    """Where, when and with what code a part of the study ran (for its timing record)."""
    return {"device": cfg.device, "card": card_name(cfg.device), "date": time.strftime("%Y-%m-%d %H:%M"),
            "commit": short_revision()}


def card_name(device: str) -> str:
    """The name of the card a CUDA device is (for the timing record); the device string otherwise."""
    if device.startswith("cuda"):
        import torch  # noqa: PLC0415

        return torch.cuda.get_device_name(torch.device(device))
    return device


def _write_timing(path, timing) -> None:
    from newton_servo.runio import atomic_write_json  # noqa: PLC0415

    atomic_write_json(path, timing)
