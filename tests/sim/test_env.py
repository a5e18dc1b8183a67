"""The environment contract: observation sizes, rewards, terminations, resets (SPEC 1, 3, 4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from conftest import make_env
from newton_servo.kernels.records import FIELD
from newton_servo.kernels.task import PRIVILEGED_DIM


@pytest.mark.parametrize("variant,dim", [("full", 12), ("no_depth", 11), ("no_proprio", 3), ("state_only", 9)])
def test_observation_dimensions(variant, dim):
    env = make_env(3, obs=variant)
    obs = env.get_observations()
    assert obs["policy"].shape == (3, dim)
    assert obs["critic"].shape == (3, dim + PRIVILEGED_DIM)
    obs, rew, done, extras = env.step(torch.zeros(3, 4))
    assert obs["policy"].shape == (3, dim) and rew.shape == (3,) and done.shape == (3,)
    assert extras["time_outs"].shape == (3,)
    full = env.obs_full_t
    cols = {"full": slice(0, 12), "no_depth": slice(0, 11), "no_proprio": slice(9, 12), "state_only": slice(0, 9)}
    torch.testing.assert_close(obs["policy"], full[:, cols[variant]])


def test_hand_computed_reward():
    env = make_env(1)
    env.body["pos_w"].assign(np.array([[0.0, 0.0, 1.0]], dtype=np.float32))
    env.body["ang_vel_b"].assign(np.array([[0.1, 0.2, 0.3]], dtype=np.float32))
    env.perception.cue.assign(np.array([[0.03, -0.04, 0.5, 1.0]], dtype=np.float32))  # depth 2.5 m
    env.episode_length.zero_()
    env.compute_rewards()
    # 0.02 s x (4 exp(-0.0025 / 0.01) + 3 exp(-0.5 / 1) + 3 - 0.01 (0.01 + 0.04 + 0.09) - 10 x 0)
    want = 0.02 * (4 * math.exp(-0.25) + 3 * math.exp(-0.5) + 3 - 0.01 * 0.14)
    assert env.reward.numpy()[0] == pytest.approx(want, rel=1e-5)
    terms = env.terms.numpy()[0]
    assert terms == pytest.approx([0.08 * math.exp(-0.25), 0.06 * math.exp(-0.5), 0.06, -0.0002 * 0.14, 0.0], rel=1e-5)
    # below the safe band: r_height = (0.3 - 0.2)^2, weight 10
    env.body["pos_w"].assign(np.array([[0.0, 0.0, 0.2]], dtype=np.float32))
    env.compute_rewards()
    assert env.terms.numpy()[0, 4] == pytest.approx(-10 * 0.01 * 0.02, rel=1e-4)
    # not visible: only the angular and height terms remain
    env.body["pos_w"].assign(np.array([[0.0, 0.0, 1.0]], dtype=np.float32))
    env.perception.cue.assign(np.zeros((1, 4), dtype=np.float32))
    env.compute_rewards()
    assert env.reward.numpy()[0] == pytest.approx(-0.02 * 0.01 * 0.14, rel=1e-4)


def test_terminations_died_vs_time_out():
    env = make_env(4, **{"sim.episode_length_s": 0.1})  # 5 policy steps
    drone = np.tile([0.0, 0.0, 1.5], (4, 1))
    drone[1, 2] = 0.05  # below 0.1 m
    drone[2, 2] = 3.6  # above 3.5 m
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (4, 1))
    quat[3] = [1.0, 0.0, 0.0, 0.0]  # rolled by pi: body z points down
    env.place(drone, drone + [3.0, 0.0, 0.0], drone_quat_xyzw=quat)
    hover = torch.zeros(4, 4)
    hover[:, 0] = env.hover_action
    _, _, done, extras = env.step(hover)
    assert done.tolist() == [0.0, 1.0, 1.0, 1.0]
    assert extras["time_outs"].tolist() == [0.0, 0.0, 0.0, 0.0]
    for _ in range(3):
        _, _, done, extras = env.step(hover)
    assert done[0] == 0.0
    _, _, done, extras = env.step(hover)  # the fifth step of env 0's episode
    assert done[0] == 1.0 and extras["time_outs"][0] == 1.0
    assert env.episode_length.numpy()[0] == 0  # auto-reset
    assert env.ep_first.numpy()[0, FIELD["length"]] == 5 and env.ep_first.numpy()[0, FIELD["time_out"]] == 1.0


def test_reset_leaves_other_envs_bit_identical():
    env = make_env(6)
    actions = torch.rand(6, 4) * 2 - 1
    for _ in range(3):
        env.step(actions)
    before_q = env.states[0].body_q.numpy().copy()
    before_obs = env.obs_full.numpy().copy()
    before_acc = env.ep_acc.numpy().copy()
    mask = np.array([1, 0, 1, 0, 0, 0], dtype=np.float32)
    env.reset_idx(np.nonzero(mask)[0])
    after_q = env.states[0].body_q.numpy()
    bpw = env.servo.bodies_per_world
    keep = [e for e in range(6) if not mask[e]]
    for e in keep:
        np.testing.assert_array_equal(after_q[e * bpw : (e + 1) * bpw], before_q[e * bpw : (e + 1) * bpw])
    np.testing.assert_array_equal(env.ep_acc.numpy()[keep], before_acc[keep])
    assert np.all(env.ep_acc.numpy()[[0, 2]] == 0.0)
    assert np.all(env.episode_length.numpy()[[0, 2]] == 0)
    np.testing.assert_array_equal(env.obs_full.numpy()[keep], before_obs[keep])
    assert not np.array_equal(env.obs_full.numpy()[[0, 2]], before_obs[[0, 2]])  # the reset ones were redrawn


def test_reset_distribution_within_ranges():
    env = make_env(256, **{"task.target_max_depth_m": 3.0, "task.target_max_lateral_m": 0.5})
    q = env.states[0].body_q.numpy().reshape(256, env.servo.bodies_per_world, 7)
    qd = env.states[0].body_qd.numpy().reshape(256, env.servo.bodies_per_world, 6)
    drone, target = q[:, env.servo.drone_body], q[:, env.servo.target_body]
    assert np.allclose(drone[:, :3], [0.0, 0.0, 1.5])
    yaw = 2 * np.arctan2(drone[:, 5], drone[:, 6])
    assert np.abs(yaw).max() <= 0.1 + 1e-6 and np.abs(drone[:, 3:5]).max() < 1e-7
    assert np.abs(qd[:, env.servo.drone_body, :3]).max() <= 0.1 + 1e-6
    rel = target[:, :3] - drone[:, :3]
    c, s = np.cos(-yaw), np.sin(-yaw)
    ahead = c * rel[:, 0] - s * rel[:, 1]
    lateral = s * rel[:, 0] + c * rel[:, 1]
    assert ahead.min() >= 1.0 - 1e-5 and ahead.max() <= 3.0 + 1e-5
    assert np.abs(lateral).max() <= 0.5 + 1e-5 and np.abs(rel[:, 2]).max() <= 1.0 + 1e-5
    assert ahead.std() > 0.4  # spread, not a constant


def test_step_runs_without_nan_for_random_actions():
    env = make_env(16)
    for _ in range(60):
        obs, rew, done, extras = env.step(torch.rand(16, 4) * 2 - 1)
        assert torch.isfinite(obs["policy"]).all() and torch.isfinite(rew).all()
    logs = extras["log"]
    assert set(logs) >= {"Episode_Reward/center", "Metrics/success", "Metrics/survival"}
    assert all(torch.isfinite(v) for v in logs.values())


def test_log_says_when_no_episode_has_finished_yet():
    """Before the first episode ends the log's values are undefined: the last one says so (0), then turns 1."""
    env = make_env(4)
    assert env.log_keys[-1] == "Metrics/has_episodes"
    hover = torch.zeros(4, 4)
    hover[:, 0] = env.hover_action
    for _ in range(3):
        env.step(hover)
        assert env.log_tensor[-1] == 0.0 and not env.log_tensor.any()
    drone = np.array([[0.0, 0.0, 0.05]] + [[0.0, 0.0, 1.5]] * 3, dtype=np.float32)  # env 0 below 0.1 m
    env.place(drone, drone + [3.0, 0.0, 0.0])
    done = env.step(hover)[2]
    assert done.tolist() == [1.0, 0.0, 0.0, 0.0]
    assert env.log_tensor[-1] == 1.0
    survival = env.log_tensor[env.log_keys.index("Metrics/survival")]
    length = env.log_tensor[env.log_keys.index("Metrics/episode_length")]
    assert survival == 0.0 and length == 4.0  # the one finished episode: died at its fourth step
    for _ in range(5):  # no more endings: the decayed mean keeps describing that episode
        env.step(hover)
    assert env.log_tensor[-1] == 1.0 and env.log_tensor[env.log_keys.index("Metrics/episode_length")] == 4.0


def test_each_steps_log_is_a_snapshot_that_later_steps_leave_alone():
    """rsl-rl keeps every step's extras["log"] until the iteration ends: they must not alias the live values."""
    env = make_env(16)
    kept = []
    for _ in range(80):
        extras = env.step(torch.rand(16, 4) * 4 - 2)[3]  # saturated: crashes end episodes, the log moves
        kept.append((extras["log"], env.log_tensor.clone()))
    for logs, at_step in kept:
        assert torch.equal(torch.stack([logs[k] for k in env.log_keys]), at_step)
    assert len({tuple(t.tolist()) for _, t in kept}) > 2  # the values did change between steps


def test_reset_tilt_and_rates_follow_their_ranges():
    """Random initial roll/pitch and body rates (the gains' tuning task) are drawn within their ranges, after every
    other draw: the drone's heading, velocity and the target stay those of a level reset with the same seed."""
    level = make_env(256)
    tilted = make_env(256, **{"reset.tilt_range_rad": 0.3, "reset.ang_vel_range_rad_s": 1.0})
    a, b = level.reset(seed=7), tilted.reset(seed=7)
    full_a, full_b = level.obs_full_t.numpy(), tilted.obs_full_t.numpy()
    g = full_b[:, 6:9]
    pitch = np.arcsin(np.clip(g[:, 0], -1, 1))  # g_b = R^T (0, 0, -1): g_x = sin(pitch), g_y = -cos(pitch) sin(roll)
    roll = np.arcsin(np.clip(-g[:, 1] / np.cos(pitch), -1, 1))
    assert np.abs(pitch).max() <= 0.3 + 1e-5 and np.abs(roll).max() <= 0.3 + 1e-5
    assert np.abs(pitch).max() > 0.25 and np.abs(roll).max() > 0.25  # the range is used, not a level start
    w = full_b[:, 3:6]
    assert np.abs(w).max() <= 1.0 + 1e-5 and np.abs(w).max() > 0.9 and np.abs(w).mean() > 0.3
    np.testing.assert_allclose(full_a[:, 3:9], np.tile([0.0, 0.0, 0.0, 0.0, 0.0, -1.0], (256, 1)), atol=1e-6)
    anchor_a, anchor_b = level.target_anchor_w.numpy(), tilted.target_anchor_w.numpy()
    np.testing.assert_allclose(anchor_a, anchor_b, atol=1e-6)  # same stream up to the new draws, target ahead
    assert not np.allclose(a["policy"].numpy(), b["policy"].numpy())
