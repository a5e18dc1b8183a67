"""The study's evaluations: which are done (on disk, with the study's settings and in this code's environment),
and running the rest."""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time

from newton_servo.runio import git_revision
from newton_servo.study_jobs import (
    CONDITIONS,
    Deadline,
    StudyConfig,
    eval_jobs,
    eval_path,
    eval_runs_and_seed,
)
from newton_servo.study_jobs import log as _log


def check_finished_evals(cfg: StudyConfig, classical_only: bool = False) -> None:
    """Every evaluation already on disk (of the classical controllers only, with `classical_only`) was made with the
    study's episodes, runs and seed (else RunError)."""
    from newton_servo.agents import CLASSICAL  # noqa: PLC0415

    for agent, cond in eval_jobs(cfg):
        if (agent in CLASSICAL or not classical_only) and eval_path(cfg, agent, cond).is_file():
            check_eval_settings(cfg, eval_path(cfg, agent, cond), *eval_runs_and_seed(cfg, agent in CLASSICAL))


def eval_done(cfg: StudyConfig, agent: str, cond: str) -> bool:
    """On disk and made in the environment this code evaluates with (an older one, made before a default changed,
    is evaluated again, so that every method of the study meets the same physics)."""
    from newton_servo.eval_env import current_settings, saved_settings  # noqa: PLC0415

    path = eval_path(cfg, agent, cond)
    return path.is_file() and saved_settings(path) == current_settings(cfg.device)


def saved_episodes(out: pathlib.Path, agent: str) -> int:
    """The episodes of `agent`'s static evaluation in the study folder `out` (RunError if there is none)."""
    from newton_servo.runio import RunError  # noqa: PLC0415

    path = out / "evals" / f"{agent}__static.json"
    try:
        return int(json.loads(path.read_text())["config"]["eval"]["episodes"])
    except (OSError, ValueError, KeyError, TypeError):
        raise RunError(f"{path} is missing or not an evaluation result: nothing to report") from None


def check_eval_settings(cfg: StudyConfig, path: pathlib.Path, want_runs: int, want_seed: int) -> None:
    """Refuse to reuse an evaluation made with another number of episodes, runs or seed than the study's."""
    from newton_servo.runio import RunError  # noqa: PLC0415

    try:
        ev = json.loads(path.read_text())["config"]["eval"]
        have = {"episodes": ev["episodes"], "runs": ev["runs"], "seed": ev["seed"]}
    except (ValueError, KeyError, TypeError):
        raise RunError(f"{path} is not an evaluation result; delete it to evaluate again") from None
    want = {"episodes": cfg.episodes, "runs": want_runs, "seed": want_seed}
    if have != want:
        raise RunError(f"{path} was evaluated with {have}, but this study asks for {want}: use another --out, or "
                       f"the same --episodes and --seeds as before")


def run_evaluations(cfg: StudyConfig, quiet: bool = False, deadline: Deadline | None = None,
                    classical_only: bool = False, only: list[tuple[str, str]] | None = None) -> tuple[float, int, int, int]:
    """Every evaluation not yet on disk or made with other environment settings (of the classical controllers only,
    with `classical_only`; of the (agent, condition) pairs in `only`, where given), none started once `deadline`
    has passed; one environment per observation variant is reused across agents. Returns (wall-clock [s],
    evaluations done, evaluations left, of those done how many replaced older ones)."""
    from newton_servo.agents import CLASSICAL, PolicyAgent, make_classical  # noqa: PLC0415
    from newton_servo.config import EnvConfig  # noqa: PLC0415
    from newton_servo.evaluate import EvalConfig, evaluate_agent  # noqa: PLC0415
    from newton_servo.runio import atomic_write_json, list_checkpoints  # noqa: PLC0415

    t0 = time.time()
    check_finished_evals(cfg, classical_only)
    mine = [(a, c) for a, c in (eval_jobs(cfg) if only is None else only) if a in CLASSICAL or not classical_only]
    todo = [(a, c) for a, c in mine if not eval_done(cfg, a, c)]
    stale = [(a, c) for a, c in todo if eval_path(cfg, a, c).is_file()]  # made in another environment
    if stale and not quiet:
        from newton_servo.eval_env import current_settings, differences, saved_settings  # noqa: PLC0415

        change = differences(saved_settings(eval_path(cfg, *stale[0])), current_settings(cfg.device))
        _log(f"{len(stale)} evaluations were made with other environment settings than this code's ({change}): "
             "evaluating them again")
    envs: dict = {}
    deadline = deadline or Deadline()
    for i, (agent, cond) in enumerate(todo):
        if deadline.passed():
            return time.time() - t0, i, len(todo) - i, sum(j in stale for j in todo[:i])
        classical = agent in CLASSICAL
        obs = "full" if classical else agent.split("-")[1]
        runs, seed = eval_runs_and_seed(cfg, classical)
        ecfg = EvalConfig(episodes=cfg.episodes, runs=runs, seed=seed, conditions=CONDITIONS[cond])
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
        res["git"] = git_revision()  # the code that made it, as a training run records
        atomic_write_json(eval_path(cfg, agent, cond), res)
        if not quiet:
            m = res["metrics"]
            _log(f"eval {i + 1}/{len(todo)} {agent} [{cond}]: reward {m['reward']['mean']:.2f}, "
                 f"success {m['success']['mean']:.3f}, survival {m['survival']['mean']:.3f}")
    return time.time() - t0, len(todo), 0, len(stale)


def _eval_env(env_cfg, ecfg):
    """A ServoEnv of the evaluation's batch size (evaluate_agent sets its task and conditions)."""
    from newton_servo.config import TaskParams  # noqa: PLC0415
    from newton_servo.env import ServoEnv  # noqa: PLC0415

    batch = min(ecfg.episodes, ecfg.max_envs)
    return ServoEnv(dataclasses.replace(env_cfg, num_envs=batch, task=TaskParams(), conditions=ecfg.conditions))
