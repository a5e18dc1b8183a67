"""The tape's gradient against central finite differences, over several horizons (`scripts/grad_check.py`).

Per horizon: the loss, the norm of d loss / d gains and of d loss / d initial state, and the largest relative error
of the tape against finite differences over the gain components that carry at least 5% of the gradient's largest
component.
"""

from __future__ import annotations

import time

import numpy as np

from newton_servo.config import EnvConfig
from newton_servo.control.agents import load_gains
from newton_servo.control.controllers import CONTROLLERS
from newton_servo.control.diff_rollout import DiffRollout, RolloutConfig
from newton_servo.control.tuning import gains_to_vector
from newton_servo.rl.diff_policy import PolicyRollout

FD_STEP = 1e-2
"""Central differences step, relative to each gain."""
SIGNIFICANT = 0.05
"""Gain components with at least this fraction of the largest gradient component are compared."""


def grad_check(controller: str, horizons: list[int], num_envs: int = 8, seed: int = 0, progress=None) -> list[dict]:
    """One row per horizon: loss, |dL/dgains|, |dL/dstate0|, the largest relative error against finite differences,
    the backward time [s]. `progress(row)` sees each row as it is measured."""
    r = DiffRollout(EnvConfig(), RolloutConfig(num_envs=num_envs, horizon=max(horizons),
                                               depth_control=controller == CONTROLLERS[1]))
    r.reset(seed=seed)
    q0, qd0 = r.states[0].body_q.numpy().copy(), r.states[0].body_qd.numpy().copy()
    g = gains_to_vector(load_gains(controller))
    rows = []
    for T in horizons:
        r.set_initial(q0, qd0)
        t0 = time.time()
        loss, grad, ds = r.gradient(g, T)
        t_grad = time.time() - t0
        errs = []
        for i in np.nonzero(np.abs(grad) >= SIGNIFICANT * np.abs(grad).max())[0]:
            eps = FD_STEP * g[i]
            vals = []
            for s in (1, -1):
                x = g.copy()
                x[i] += s * eps
                r.set_initial(q0, qd0)
                vals.append(r.loss_at(x, T))
            fd = (vals[0] - vals[1]) / (2 * eps)
            errs.append(abs(grad[i] - fd) / max(abs(fd), 1e-9))
        state_norm = float(np.sqrt(np.sum(ds["body_q"] ** 2) + np.sum(ds["body_qd"] ** 2)))
        rows.append({"horizon": T, "loss": loss, "grad_norm": float(np.linalg.norm(grad)), "state_grad_norm": state_norm,
                     "max_rel_error": float(max(errs)), "backward_s": t_grad})
        if progress:
            progress(rows[-1])
    return rows


def policy_grad_check(params: list[np.ndarray], horizons: list[int], directions: int = 16, seeds=(0, 1, 2),
                      num_envs: int = 8, hidden_dims=(64, 64), activation: str = "elu", progress=None) -> list[dict]:
    """The gradient of the APG loss with respect to the actor's parameters `params` (issue 29), per horizon: along
    `directions` random unit directions, the tape's directional derivative against central differences (the median
    and largest relative error over directions whose difference exceeds 1e-4, pooled over `seeds`), and over the
    seeds (each its own initial states) the gradient's norm (mean, std) and the mean cosine between two seeds'
    gradients."""
    r = PolicyRollout(EnvConfig(num_envs=num_envs), RolloutConfig(num_envs=num_envs, horizon=max(horizons)),
                      tuple(hidden_dims), activation)
    rng = np.random.default_rng(12345)
    dirs = []
    for _ in range(directions):
        d = [rng.normal(size=p.shape) for p in params]
        norm = np.sqrt(sum(float((x ** 2).sum()) for x in d))
        dirs.append([(x / norm).astype(np.float32) for x in d])

    def loss(ps, seed, T):
        r.start(seed)
        r.set_parameters(ps)
        r.forward(T)
        return float(r.loss.numpy()[0])

    rows = []
    for T in horizons:
        errs, flat, t0 = [], [], time.time()
        for seed in seeds:
            r.start(seed)
            r.set_parameters(params)
            tape = r.record(T)
            tape.backward(loss=r.loss)
            grads = r.parameter_grads()
            tape.zero()
            flat.append(np.concatenate([g.ravel() for g in grads]).astype(np.float64))
            for d in dirs:
                analytic = sum(float((g * x).sum()) for g, x in zip(grads, d, strict=True))
                fd = (loss([p + FD_STEP * x for p, x in zip(params, d, strict=True)], seed, T)
                      - loss([p - FD_STEP * x for p, x in zip(params, d, strict=True)], seed, T)) / (2 * FD_STEP)
                if abs(fd) > 1e-4:
                    errs.append(abs(analytic - fd) / abs(fd))
        norms = np.array([np.linalg.norm(f) for f in flat])
        cos = [float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-30)) for i, a in enumerate(flat)
               for b in flat[i + 1:]]
        rows.append({"horizon": T, "directions_compared": len(errs),
                     "median_rel_error": float(np.median(errs)) if errs else float("nan"),
                     "max_rel_error": float(np.max(errs)) if errs else float("nan"),
                     "grad_norm_mean": float(norms.mean()), "grad_norm_std": float(norms.std()),
                     "seed_cosine": float(np.mean(cos)) if cos else float("nan"), "wall_s": time.time() - t0})
        if progress:
            progress(rows[-1])
    return rows
