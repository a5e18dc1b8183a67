"""The study's evaluations: which are done (on disk, with the study's settings and in this code's environment),
and running the rest."""

from __future__ import annotations

import dataclasses
import pathlib
import time

from newton_servo.config import EnvConfig, TaskParams
from newton_servo.control.agents import PolicyAgent, make_classical
from newton_servo.evaluation.protocol import EvalConfig, evaluate_agent
from newton_servo.evaluation.settings import current_settings, differences, saved_settings
from newton_servo.rl.selection import run_policy
from newton_servo.runio import RunError, atomic_write_json, git_revision, read_json
from newton_servo.sim.env import ServoEnv
from newton_servo.study.jobs import (
    CONDITIONS,
    Deadline,
    EvalJob,
    StudyConfig,
    eval_path,
    eval_runs_and_seed,
    legacy_runs_and_seed,
    log,
    run_dir,
)


@dataclasses.dataclass(frozen=True)
class EvalPart:
    """What a call of `run_evaluations` did."""

    wall_s: float
    done: int
    left: int
    """Not started (the deadline had passed)."""
    replaced: int
    """Of those done, how many replaced evaluations made in another environment."""


def check_finished_evals(cfg: StudyConfig, jobs: list[EvalJob]) -> None:
    """Every one of `jobs` already on disk was made with the study's episodes, runs and its own seed (else
    RunError): learned seed k's from episode set k, a controller's from episode set 0, or the seeds of a study made
    before the pairing (`jobs.LEGACY_EVAL_SEEDS`)."""
    for job in jobs:
        if eval_path(cfg, job).is_file():
            check_eval_settings(cfg, eval_path(cfg, job), *eval_runs_and_seed(cfg, job),
                                legacy=legacy_runs_and_seed(cfg, job))


def eval_done(cfg: StudyConfig, job: EvalJob) -> bool:
    """On disk and made in the environment this code evaluates with (an older one, made before a default changed,
    is evaluated again, so that every method of the study meets the same physics)."""
    path = eval_path(cfg, job)
    return path.is_file() and saved_settings(path) == current_settings(cfg.device)


def saved_episodes(cfg: StudyConfig, job: EvalJob) -> int:
    """The episodes of an evaluation in the study folder (RunError if there is none)."""
    path = eval_path(cfg, job)
    episodes = read_json(path, "config", "eval", "episodes")
    if not isinstance(episodes, int):
        raise RunError(f"{path} is missing or not an evaluation result: nothing to report")
    return episodes


def check_eval_settings(cfg: StudyConfig, path: pathlib.Path, want_runs: int, want_seed: int,
                        legacy: tuple[int, int] | None = None) -> None:
    """Refuse to reuse an evaluation made with another number of episodes, runs or seed than the study's; `legacy`
    (runs, seed) is also accepted (the same evaluation in a study made before the pairing)."""
    ev = read_json(path, "config", "eval")
    try:
        have = {"episodes": ev["episodes"], "runs": ev["runs"], "seed": ev["seed"]}
    except (KeyError, TypeError):
        raise RunError(f"{path} is not an evaluation result; delete it to evaluate again") from None
    want = {"episodes": cfg.episodes, "runs": want_runs, "seed": want_seed}
    old = {"episodes": cfg.episodes, "runs": legacy[0], "seed": legacy[1]} if legacy else want
    if have not in (want, old):
        raise RunError(f"{path} was evaluated with {have}, but this study asks for {want}: use another --out, or "
                       f"the same --episodes and --seeds as before")


def run_evaluations(cfg: StudyConfig, jobs: list[EvalJob], quiet: bool = False,
                    deadline: Deadline | None = None) -> EvalPart:
    """Every one of `jobs` not yet on disk or made with other environment settings, none started once `deadline`
    has passed; one environment per observation variant is reused across agents."""
    t0 = time.time()
    check_finished_evals(cfg, jobs)
    todo = [job for job in jobs if not eval_done(cfg, job)]
    stale = [job for job in todo if eval_path(cfg, job).is_file()]  # made in another environment
    if stale and not quiet:
        change = differences(saved_settings(eval_path(cfg, stale[0])), current_settings(cfg.device))
        log(f"{len(stale)} evaluations were made with other environment settings than this code's ({change}): "
            "evaluating them again")
    envs: dict = {}
    deadline = deadline or Deadline()
    if cfg.ray is not None:
        return _run_on_cluster(cfg, todo, stale, quiet, deadline, t0)
    for i, job in enumerate(todo):
        if deadline.passed():
            return EvalPart(time.time() - t0, i, len(todo) - i, sum(j in stale for j in todo[:i]))
        res = evaluate_job(cfg, job, envs)
        atomic_write_json(eval_path(cfg, job), res)
        if not quiet:
            log_eval(i + 1, len(todo), f"{job.agent} [{job.condition}]", res)
    return EvalPart(time.time() - t0, len(todo), 0, len(stale))


def log_eval(i: int, n: int, what: str, res: dict) -> None:
    m = res["metrics"]
    log(f"eval {i}/{n} {what}: reward {m['reward']['mean']:.2f}, success {m['success']['mean']:.3f}, survival "
        f"{m['survival']['mean']:.3f}")


def _run_on_cluster(cfg: StudyConfig, todo: list[EvalJob], stale: list[EvalJob], quiet: bool, deadline: Deadline,
                    t0: float) -> EvalPart:
    """`run_evaluations` as Ray tasks, each sent the files of the policy it evaluates."""
    from newton_servo.study import cluster  # noqa: PLC0415 (imports Ray)

    remote = [cluster.RemoteEval(eval_path(cfg, job), evaluate_job, cfg, (job, {}), job, () if job.method.classical
                                 else tuple(cluster.policy_files(run_dir(cfg, job.method.run(job.seed)))))
              for job in todo]
    done: list[EvalJob] = []

    def logged(job: EvalJob, res: dict) -> None:
        done.append(job)
        if not quiet:
            log_eval(len(done), len(todo), f"{job.agent} [{job.condition}]", res)

    left = cluster.remote_evaluations(cfg.ray, cfg.device, remote, logged, deadline)
    return EvalPart(time.time() - t0, len(done), left, sum(j in stale for j in done))


def eval_config(cfg: StudyConfig, job: EvalJob) -> EvalConfig:
    """The protocol of one evaluation: the study's episodes, the job's runs and seed (its episode sets), condition."""
    runs, seed = eval_runs_and_seed(cfg, job)
    return EvalConfig(episodes=cfg.episodes, runs=runs, seed=seed, conditions=CONDITIONS[job.condition])


def evaluate_job(cfg: StudyConfig, job: EvalJob, envs: dict) -> dict:
    """The result of one evaluation (as written to its file), in an environment of `envs` (one per observation
    variant, made on first use and reused)."""
    method = job.method
    ecfg = eval_config(cfg, job)
    env_cfg = EnvConfig(device=cfg.device, obs=method.obs)
    if method.classical:
        make = lambda env, k=method.controller: make_classical(k, env)  # noqa: E731
    else:
        policy = PolicyAgent(run_policy(run_dir(cfg, method.run(job.seed))), cfg.device)
        make = lambda env, p=policy: p  # noqa: E731
    if method.obs not in envs:  # of the evaluation's batch size (evaluate_agent sets its task and conditions)
        batch = min(ecfg.episodes, ecfg.max_envs)
        envs[method.obs] = ServoEnv(dataclasses.replace(env_cfg, num_envs=batch, task=TaskParams(),
                                                        conditions=ecfg.conditions))
    res = evaluate_agent(make, env_cfg, ecfg, label=job.agent, progress=False, env=envs[method.obs])
    res["condition"] = job.condition
    res["git"] = git_revision()  # the code that made it, as a training run records
    return res
