"""Gain tuning of the classical servo controllers on the tuning task (`tuning_env_config`).

The tuning task is the hard static setting (p = 1, no evaluation perturbation) with random initial roll and
pitch and body rates (`TUNING_RESET`): from a level start at rest nothing excites roll or pitch (the 2D law's
outer loop commands only thrust and yaw), so their gains would get no signal. Its episodes are drawn from
reset seeds at TUNING_SEED_BASE and above, apart from every training and evaluation seed (those lie below
10^9); the held-out tuning episodes (TUNING_HELDOUT_SEED) are apart from the search's.

Search (`cem_tune`): the cross-entropy method over the log of the gains the law uses (`gains_used`: 2D ten,
3D twelve; signs, limits and unused gains fixed). A whole population is scored in one batched rollout:
candidate k drives environments [k E, (k + 1) E), and every candidate meets the same E initial conditions
(common random numbers), so differences between candidates are differences between gains. The score is the
mean episode reward, the reward every method is judged by.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from newton_servo.config import ConditionsConfig, EnvConfig, ResetConfig, TaskParams
from newton_servo.control.agents import make_classical
from newton_servo.control.controllers import GAIN_NAMES, ServoGains, gains_used
from newton_servo.kernels.records import FIELD
from newton_servo.sim.env import ServoEnv, seed_rng_states


TUNING_RESET = dataclasses.replace(ResetConfig(), tilt_range_rad=0.3, ang_vel_range_rad_s=1.0)
"""The tuning task's initial state: roll and pitch uniform in +-0.3 rad, body rates uniform in +-1 rad/s per axis."""
TUNING_SEED_BASE = 3_000_000_000
"""Reset seed of the tuning episodes: TUNING_SEED_BASE + 100,003 seed + generation (or Adam step)."""
TUNING_HELDOUT_SEED = TUNING_SEED_BASE + 90_000
"""Reset seed of held-out tuning episodes: the tuning task, never met by a search of fewer than 90,000 steps."""


def tuning_seed(seed: int, step: int) -> int:
    """The reset seed of a tuner's `step` (generation, Adam step; 50,000: the final re-scoring) with `seed`."""
    return TUNING_SEED_BASE + 100_003 * seed + step


def tuning_env_config(env_cfg: EnvConfig, num_envs: int | None = None) -> EnvConfig:
    """`env_cfg` on the tuning task: hard static, no perturbation, tilted and rotating initial states."""
    return dataclasses.replace(env_cfg, num_envs=num_envs or env_cfg.num_envs, task=TaskParams(),
                               conditions=ConditionsConfig(), reset=TUNING_RESET)


def tuning_task_record() -> dict:
    """What the gains file records of the tuning task."""
    return {"setting": "hard static (p = 1), no perturbation", "reset": dataclasses.asdict(TUNING_RESET),
            "reset_seeds": f"from {TUNING_SEED_BASE:,} (training and evaluation seeds lie below 10^9)"}


@dataclasses.dataclass(frozen=True)
class CEMConfig:
    population: int = 24
    elites: int = 6
    generations: int = 10
    episodes_per_candidate: int = 48
    init_log_std: float = 0.7
    """Initial spread of log-gains (a factor of ~2 either way)."""
    min_log_std: float = 0.1
    smoothing: float = 0.7
    """Weight of the elites in each update of the sampling mean and spread (the rest keeps the old)."""
    seed: int = 0


def gains_to_vector(g: ServoGains) -> np.ndarray:
    return np.array([getattr(g, n) for n in GAIN_NAMES], dtype=np.float64)


def vector_to_gains(x, base: ServoGains | None = None) -> ServoGains:
    base = base or ServoGains()
    return dataclasses.replace(base, **{n: float(v) for n, v in zip(GAIN_NAMES, x)})


def score_population(env, kind: str, gain_matrix: np.ndarray, episodes: int, seed: int, crn: bool = True) -> np.ndarray:
    """Mean episode reward of each row of `gain_matrix` (P, 12) over `episodes` episodes each; with `crn`
    every row meets the same initial conditions."""
    pop = gain_matrix.shape[0]
    if env.num_envs != pop * episodes:
        raise ValueError(f"{pop} candidates x {episodes} episodes need {pop * episodes} environments, not {env.num_envs}")
    per_env = np.repeat(gain_matrix, episodes, axis=0)
    agent = make_classical(kind, env, gains=ServoGains(), gain_matrix=per_env)
    if crn:  # every candidate's episodes start from the same E streams
        obs = env.reset(rng_states=np.tile(seed_rng_states(seed, episodes), pop))
    else:  # the streams of `seed`, drawn on by one reset first (as the tuned gains were found)
        env.reset(seed=seed)
        obs = env.reset()
    agent.reset(None)
    for _ in range(env.max_episode_length):
        obs, _, done, _ = env.step(agent(obs, env.obs_full_t))
        agent.reset(done)
    reward = env.ep_first.numpy()[:, FIELD["reward"]].reshape(pop, episodes)
    return reward.mean(axis=1)


def cem_tune(kind: str, env_cfg: EnvConfig, cfg: CEMConfig = CEMConfig(), start: ServoGains | None = None,
             progress=print) -> dict:
    """Cross-entropy search of the gains `kind` uses, on `env_cfg` (give it `tuning_env_config`; its task is set
    to the hard one); returns the best gains with the search's record."""
    rng = np.random.default_rng(cfg.seed)
    start = start or ServoGains()
    used = np.array([n in gains_used(kind) for n in GAIN_NAMES])
    base = np.log(gains_to_vector(start))
    mean = base[used]
    std = np.full_like(mean, cfg.init_log_std)
    env_cfg = dataclasses.replace(env_cfg, num_envs=cfg.population * cfg.episodes_per_candidate, task=TaskParams())
    env = ServoEnv(env_cfg)
    best_x, best_score, history = None, -math.inf, []
    t0 = time.time()

    def full(x):  # (P, used) log-gains -> (P, 12) gains, the unused ones at the start
        out = np.tile(base, (x.shape[0], 1))
        out[:, used] = x
        return np.exp(out)

    for gen in range(cfg.generations):
        x = mean + std * rng.standard_normal((cfg.population, mean.size))
        x[0] = mean  # keep the current mean in the population
        scores = score_population(env, kind, full(x), cfg.episodes_per_candidate, seed=tuning_seed(cfg.seed, gen))
        order = np.argsort(-scores)
        elite = x[order[: cfg.elites]]
        mean = (1 - cfg.smoothing) * mean + cfg.smoothing * elite.mean(axis=0)
        std = np.maximum((1 - cfg.smoothing) * std + cfg.smoothing * elite.std(axis=0), cfg.min_log_std)
        if scores[order[0]] > best_score:
            best_score, best_x = float(scores[order[0]]), x[order[0]].copy()
        history.append({"generation": gen + 1, "best": float(scores[order[0]]), "mean": float(scores.mean()),
                        "elite_mean": float(scores[order[: cfg.elites]].mean()), "wall_s": time.time() - t0})
        if progress:
            progress(f"  {kind} CEM generation {gen + 1}/{cfg.generations}: best {scores[order[0]]:.2f}, "
                     f"elite mean {history[-1]['elite_mean']:.2f}, population mean {scores.mean():.2f} "
                     f"[{time.time() - t0:.0f} s]")
    # the final mean and the best sample, re-scored on fresh initial conditions; keep the better one
    finals = full(np.stack([mean, best_x]))
    half = cfg.population // 2
    rescored = score_population(env, kind, np.repeat(finals, half, axis=0), cfg.episodes_per_candidate,
                                seed=tuning_seed(cfg.seed, 50_000), crn=False)
    pick = 0 if rescored[:half].mean() >= rescored[half:].mean() else 1
    return {
        "gains": vector_to_gains(finals[pick], start),
        "search_score": float(rescored[pick * half : (pick + 1) * half].mean()),
        "history": history,
        "wall_s": time.time() - t0,
        "config": dataclasses.asdict(cfg),
    }


def heldout_score(kind: str, gains: list[ServoGains], env_cfg: EnvConfig, episodes: int = 200) -> np.ndarray:
    """Mean episode reward of each of `gains` on `episodes` held-out episodes of the tuning task (the same ones for
    every entry): how a tuning generalises beyond the episodes it was searched on."""
    env = ServoEnv(tuning_env_config(env_cfg, num_envs=len(gains) * episodes))
    matrix = np.stack([gains_to_vector(g) for g in gains])
    return score_population(env, kind, matrix, episodes, seed=TUNING_HELDOUT_SEED)
