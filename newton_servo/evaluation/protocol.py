"""Evaluation protocol (SPEC 4): N episodes per run, several runs, mean +- std of every metric.

One run resets `episodes` environments with its own seed and steps them for one full horizon; each
environment's first episode is the run's record of it. Metrics of a run pool its episodes:

    reward, episode_length       mean over episodes
    center_error, depth_error    over visible steps: sum of errors / number of visible steps
    visibility, success          fraction of all evaluation steps
    survival                     fraction of episodes that reach the time limit
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from newton_servo.config import ConditionsConfig, EnvConfig, SimConfig, TaskParams, to_dict
from newton_servo.kernels.records import FIELD, REWARD_TERMS
from newton_servo.sim.env import ServoEnv

METRICS = ("reward", "episode_length", "center_error", "depth_error", "visibility", "success", "survival")
"""SPEC 4's metrics (the study's tables)."""
EXTRA_METRICS = ("lock", "reacquire_rate", "reacquire_time_s")
"""Beside them (issue 27), printed by evaluate.py: `lock`, the share of visible steps whose cue lies on the true
target, not a decoy (its ground-truth projection); `reacquire_rate`, the share of target losses (visible, then not)
after which the cue is back on the true target within `ConditionsConfig.reacquire_window_s` (a loss still open at
the time limit is not counted; one open at a crash counts as not re-acquired); `reacquire_time_s`, the mean time
from loss to re-acquisition over the re-acquired ones. Both are NaN for runs without a loss."""


@dataclass(frozen=True)
class EvalConfig:
    """An evaluation: how many episodes and runs, under which conditions."""

    episodes: int = 200
    runs: int = 5
    seed: int = 0
    """Run r uses seed + r."""
    max_envs: int = 1000
    """Episodes run in parallel batches of at most this many environments."""
    conditions: ConditionsConfig = field(default_factory=ConditionsConfig)
    task: TaskParams = field(default_factory=TaskParams)
    """The task evaluated on: the hard static setting of SPEC 4 (p = 1), or the final task a policy was trained to."""


def run_metrics(records: np.ndarray, policy_dt_s: float = SimConfig().policy_dt_s) -> dict[str, float]:
    """Metrics of one run from its (episodes, EPISODE_FIELDS) records (steps of `policy_dt_s`)."""
    r = np.asarray(records, dtype=np.float64)
    length = r[:, FIELD["length"]].sum()
    visible = r[:, FIELD["visible_steps"]].sum()
    losses, back = r[:, FIELD["losses"]].sum(), r[:, FIELD["reacquired"]].sum()
    out = {
        "reward": float(r[:, FIELD["reward"]].mean()),
        "episode_length": float(r[:, FIELD["length"]].mean()),
        "center_error": float(r[:, FIELD["center_error_sum"]].sum() / visible) if visible > 0 else math.nan,
        "depth_error": float(r[:, FIELD["depth_error_sum"]].sum() / visible) if visible > 0 else math.nan,
        "visibility": float(visible / length) if length > 0 else 0.0,
        "success": float(r[:, FIELD["success_steps"]].sum() / length) if length > 0 else 0.0,
        "survival": float(r[:, FIELD["time_out"]].mean()),
        "lock": float(r[:, FIELD["locked_steps"]].sum() / visible) if visible > 0 else math.nan,
        "reacquire_rate": float(back / losses) if losses > 0 else math.nan,
        "reacquire_time_s": float(r[:, FIELD["reacquire_steps"]].sum() * policy_dt_s / back) if back > 0 else math.nan,
        "losses": float(losses),
    }
    for term in REWARD_TERMS:
        out[f"term/{term}"] = float(r[:, FIELD[term]].mean())
    return out


def rollout_first_episodes(env, agent, seed: int, recorder=None) -> np.ndarray:
    """Reset every environment with `seed`, run one horizon, return each one's first-episode record.

    A `recorder` (see `newton_servo.evaluation.recording`) sees every step of the first few environments.
    """
    obs = env.reset(seed=seed)
    agent.reset(None)
    if recorder is not None:
        recorder.begin(env)
    for _ in range(env.max_episode_length):
        actions = agent(obs, env.obs_full_t)
        obs, _, done, _ = env.step(actions)
        agent.reset(done)
        if recorder is not None:
            recorder.step(env, actions, done)
    if recorder is not None:
        recorder.end(env)
    if (env.episodes_done.numpy() < 1).any():
        raise RuntimeError("an episode outlived the horizon; the evaluation records are incomplete")
    return env.ep_first.numpy().copy()


def summarise(per_run: list[dict[str, float]]) -> dict[str, dict]:
    """mean +- std (over runs, ddof 0 for a single run) of every metric."""
    out = {}
    for key in per_run[0]:
        vals = np.array([r[key] for r in per_run], dtype=np.float64)
        finite = vals[np.isfinite(vals)]
        out[key] = {
            "mean": float(finite.mean()) if finite.size else math.nan,
            "std": float(finite.std(ddof=1)) if finite.size > 1 else 0.0,
            "runs": [float(v) for v in vals],
        }
    return out


def evaluate_agent(make_agent, env_cfg: EnvConfig, eval_cfg: EvalConfig, label: str = "", progress: bool = True,
                   env=None, recorder=None) -> dict:
    """Run the protocol. `make_agent(env)` builds the agent for an environment of the batch size; a
    `recorder` records the first episodes of the first run."""
    batch = min(eval_cfg.episodes, eval_cfg.max_envs)
    env_cfg = dataclasses.replace(env_cfg, num_envs=batch, task=eval_cfg.task, conditions=eval_cfg.conditions)
    if env is None or env.num_envs != batch:
        env = ServoEnv(env_cfg)
    else:
        env.set_task_params(eval_cfg.task)
        env.set_conditions(eval_cfg.conditions)
    agent = make_agent(env)
    per_run = []
    t_start = time.time()
    for run in range(eval_cfg.runs):
        seed = eval_cfg.seed + run
        chunks, left, k = [], eval_cfg.episodes, 0
        while left > 0:
            rec = rollout_first_episodes(env, agent, seed=seed * 100_003 + k,
                                         recorder=recorder if run == 0 and k == 0 else None)
            chunks.append(rec[: min(left, batch)])
            left -= batch
            k += 1
        m = run_metrics(np.concatenate(chunks), env_cfg.sim.policy_dt_s)
        per_run.append(m)
        if progress:
            print(f"  {label} run {run + 1}/{eval_cfg.runs} (seed {seed}): reward {m['reward']:.2f}, "
                  f"success {m['success']:.3f}, survival {m['survival']:.3f} [{time.time() - t_start:.1f} s]",
                  flush=True)
    recorded = dataclasses.replace(env_cfg, scene=env_cfg.scene.recorded())  # the scene named with no machine path
    return {
        "metrics": summarise(per_run),
        "config": {"agent": label, "eval": to_dict(eval_cfg), "env": to_dict(recorded),
                   **({"gains": to_dict(agent.controller.gains)} if hasattr(agent, "controller") else {})},
        "wall_s": time.time() - t_start,
    }
