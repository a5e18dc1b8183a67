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

from newton_servo.config import REWARD_TERMS, ConditionsConfig, EnvConfig, TaskParams, to_dict
from newton_servo.kernels.params import EPISODE_FIELD_NAMES

METRICS = ("reward", "episode_length", "center_error", "depth_error", "visibility", "success", "survival")
METRIC_LABELS = {
    "reward": "reward",
    "episode_length": "episode length",
    "center_error": "centre error",
    "depth_error": "depth error [m]",
    "visibility": "visibility",
    "success": "success",
    "survival": "survival",
}
F = {name: i for i, name in enumerate(EPISODE_FIELD_NAMES)}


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


def run_metrics(records: np.ndarray) -> dict[str, float]:
    """Metrics of one run from its (episodes, EPISODE_FIELDS) records."""
    r = np.asarray(records, dtype=np.float64)
    length = r[:, F["length"]].sum()
    visible = r[:, F["visible_steps"]].sum()
    out = {
        "reward": float(r[:, F["reward"]].mean()),
        "episode_length": float(r[:, F["length"]].mean()),
        "center_error": float(r[:, F["center_error_sum"]].sum() / visible) if visible > 0 else math.nan,
        "depth_error": float(r[:, F["depth_error_sum"]].sum() / visible) if visible > 0 else math.nan,
        "visibility": float(visible / length) if length > 0 else 0.0,
        "success": float(r[:, F["success_steps"]].sum() / length) if length > 0 else 0.0,
        "survival": float(r[:, F["time_out"]].mean()),
    }
    for term in REWARD_TERMS:
        out[f"term/{term}"] = float(r[:, F[term]].mean())
    return out


def rollout_first_episodes(env, agent, seed: int, recorder=None) -> np.ndarray:
    """Reset every environment with `seed`, run one horizon, return each one's first-episode record.

    A `recorder` (see `newton_servo.recording`) sees every step of the first few environments.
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
    from newton_servo.env import ServoEnv  # noqa: PLC0415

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
        m = run_metrics(np.concatenate(chunks))
        per_run.append(m)
        if progress:
            print(f"  {label} run {run + 1}/{eval_cfg.runs} (seed {seed}): reward {m['reward']:.2f}, "
                  f"success {m['success']:.3f}, survival {m['survival']:.3f} [{time.time() - t_start:.1f} s]",
                  flush=True)
    return {
        "metrics": summarise(per_run),
        "config": {"agent": label, "eval": to_dict(eval_cfg), "env": to_dict(env_cfg),
                   **({"gains": to_dict(agent.controller.gains)} if hasattr(agent, "controller") else {})},
        "wall_s": time.time() - t_start,
    }


def with_runs_kept(text: str, kept: int, total: int) -> str:
    """`text`, followed by how many runs it is over where some were left out as non-finite."""
    return f"{text} ({kept} of {total} runs)" if kept < total else text


def fmt(mean: float, std: float, digits: int, runs=()) -> str:
    """'mean +- std' over the finite values of `runs`."""
    if not math.isfinite(mean):
        return "n/a"
    return with_runs_kept(f"{mean:.{digits}f} +- {std:.{digits}f}", sum(math.isfinite(v) for v in runs), len(runs))


DIGITS = {"reward": 2, "episode_length": 1, "center_error": 4, "depth_error": 4, "visibility": 3, "success": 4,
          "survival": 3}


def format_table(results: dict[str, dict], metrics=METRICS) -> str:
    """A Markdown table: one row per agent, one column per metric (mean +- std over runs)."""
    head = "| agent | " + " | ".join(METRIC_LABELS[m] for m in metrics) + " |"
    rule = "|---|" + "---|" * len(metrics)
    rows = [head, rule]
    for name, res in results.items():
        cells = [fmt(s["mean"], s["std"], DIGITS[m], s.get("runs", ())) for m, s in ((m, res["metrics"][m]) for m in metrics)]
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(rows)
