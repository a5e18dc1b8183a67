"""Gain tuning by gradient: Adam on the log-gains the law uses, through the differentiable rollout.

Each step draws fresh initial conditions (the reset distribution of the given config: pass
`tuning.tuning_env_config` for the tuning task, from its reset seeds), runs a
truncated window of `horizon` policy steps on the tape and takes the gradient of the negated servo
reward. Truncation keeps the gradient informative: over the full 500-step horizon it grows with the
closed loop's sensitivity (see `scripts/grad_check.py`), while a window of a few seconds already
covers the loop's response. The gradient of the log-gains is clipped to `grad_clip` in norm.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from newton_servo.config import EnvConfig
from newton_servo.control.controllers import CONTROLLERS, GAIN_NAMES, ServoGains, gains_used
from newton_servo.control.diff_rollout import DiffRollout, RolloutConfig
from newton_servo.control.tuning import tuning_seed

NAIVE_GAIN = 0.1
"""The naive start of both tuning methods in the comparison: every gain 0.1 (signs fixed)."""


def naive_gains() -> ServoGains:
    return dataclasses.replace(ServoGains(), **{n: NAIVE_GAIN for n in GAIN_NAMES})


@dataclasses.dataclass(frozen=True)
class GradConfig:
    steps: int = 100
    num_envs: int = 64
    horizon: int = 150
    """Policy steps per window (3 s)."""
    lr: float = 0.05
    """Adam step on the log-gains."""
    grad_clip: float = 1.0
    seed: int = 0
    resample: bool = True
    """Fresh initial conditions every step (False: the same batch every step, for tests)."""


def gradient_tune(kind: str, env_cfg: EnvConfig, cfg: GradConfig = GradConfig(), start: ServoGains | None = None,
                  progress=print) -> dict:
    """Adam on the log-gains of `kind` from `start` (default: the naive start)."""
    start = start or naive_gains()
    rollout = DiffRollout(env_cfg, RolloutConfig(num_envs=cfg.num_envs, horizon=cfg.horizon,
                                                 depth_control=kind == CONTROLLERS[1]))
    theta = np.log(np.array([getattr(start, n) for n in GAIN_NAMES], dtype=np.float64))
    used = np.array([n in gains_used(kind) for n in GAIN_NAMES])
    m, v = np.zeros_like(theta), np.zeros_like(theta)
    b1, b2, eps = 0.9, 0.999, 1e-8
    history = []
    t0 = time.time()
    for step in range(cfg.steps):
        rollout.reset(seed=tuning_seed(cfg.seed, step if cfg.resample else 0))
        g = np.exp(theta)
        loss, dg, _ = rollout.gradient(g)
        grad = dg * g  # d loss / d log g
        grad = np.where(np.isfinite(grad) & used, grad, 0.0)  # a gain the law does not use stays
        norm = float(np.linalg.norm(grad))
        if norm > cfg.grad_clip:
            grad *= cfg.grad_clip / norm
        m = b1 * m + (1 - b1) * grad
        v = b2 * v + (1 - b2) * grad * grad
        theta -= cfg.lr * (m / (1 - b1 ** (step + 1))) / (np.sqrt(v / (1 - b2 ** (step + 1))) + eps)
        theta = np.clip(theta, math.log(1e-4), math.log(20.0))
        history.append({"step": step + 1, "loss": loss, "grad_norm": norm, "wall_s": time.time() - t0})
        if progress and ((step + 1) % 10 == 0 or step == 0):
            progress(f"  {kind} Adam step {step + 1}/{cfg.steps}: window loss {loss:.3f} (reward {-loss:.2f} per "
                     f"{cfg.horizon * env_cfg.sim.policy_dt_s:.0f} s), |grad| {norm:.3g} [{time.time() - t0:.0f} s]")
    gains = dataclasses.replace(start, **{n: float(x) for n, x in zip(GAIN_NAMES, np.exp(theta))})
    return {
        "gains": gains,
        "history": history,
        "wall_s": time.time() - t0,
        "how": (f"Adam (lr {cfg.lr}) on log-gains from the naive start (every gain {NAIVE_GAIN}), {cfg.steps} steps, "
                f"each a {cfg.horizon}-step window of {cfg.num_envs} fresh tuning-task episodes through Newton XPBD on a "
                f"wp.Tape; analytic cue; gradient norm clipped at {cfg.grad_clip}; seed {cfg.seed}"),
        "config": dataclasses.asdict(cfg),
    }
