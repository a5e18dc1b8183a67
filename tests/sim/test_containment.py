"""Non-finite and blown-up states and actions are contained: the environment resets them, the others run on."""

from __future__ import annotations

import numpy as np
import torch

from conftest import make_env
from newton_servo.kernels.records import FIELD


def test_nan_in_one_env_is_reset_and_contained():
    env = make_env(8)
    ref = make_env(8)
    actions = torch.rand(8, 4) * 2 - 1
    for e in (env, ref):
        for _ in range(3):
            e.step(actions)
    q = env.states[0].body_q.numpy()
    b = 3 * env.servo.bodies_per_world + env.servo.drone_body
    q[b, 0] = np.nan
    q[b, 4] = np.inf
    env.states[0].body_q.assign(q)
    obs, rew, done, extras = env.step(actions)
    _, rew_ref, done_ref, _ = ref.step(actions)
    assert torch.isfinite(obs["policy"]).all() and torch.isfinite(obs["critic"]).all() and torch.isfinite(rew).all()
    assert done[3] == 1.0 and extras["time_outs"][3] == 0.0 and rew[3] == 0.0
    others = [i for i in range(8) if i != 3]
    torch.testing.assert_close(rew[others], rew_ref[others], rtol=0, atol=0)
    assert env.ep_last.numpy()[3, FIELD["diverged"]] == 1.0  # the episode record says why it ended
    assert float(extras["log"]["Episode_Termination/diverged"]) > 0.0
    assert np.isfinite(env.states[0].body_q.numpy()).all()  # the reset put a finite state back
    for _ in range(5):
        obs, rew, done, extras = env.step(actions)
        assert torch.isfinite(obs["policy"]).all() and torch.isfinite(rew).all()


def test_blown_up_state_counts_as_diverged():
    env = make_env(3)
    qd = env.states[0].body_qd.numpy()
    qd[1 * env.servo.bodies_per_world + env.servo.drone_body, 3:] = [3.0e3, -2.0e3, 0.0]  # rad/s: far past any flight
    env.states[0].body_qd.assign(qd)
    _, rew, done, extras = env.step(torch.zeros(3, 4))
    assert done[1] == 1.0 and rew[1] == 0.0 and extras["time_outs"][1] == 0.0
    assert env.ep_last.numpy()[1, FIELD["diverged"]] == 1.0
    assert done[0] == 0.0 and done[2] == 0.0


def test_nonfinite_actions_are_ignored():
    env = make_env(2)
    a = torch.tensor([[float("nan"), float("inf"), -float("inf"), 0.0], [0.0, 0.0, 0.0, 0.0]])
    obs, rew, done, _ = env.step(a)
    assert torch.isfinite(obs["policy"]).all() and torch.isfinite(rew).all()
    assert np.isfinite(env.smoothed.numpy()).all()
