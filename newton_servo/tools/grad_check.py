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
