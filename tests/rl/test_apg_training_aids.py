"""The APG/SHAC training aids (issue 29), each off by default and a term of the training loss or of the rollout
alone: the depth and height pulls against NumPy, exploration noise against NumPy's actor plus its draw, the run's
curriculum and its best-policy selection, the time limit's stop."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from newton_servo.config import EnvConfig, apply_overrides
from newton_servo.control.diff_rollout import RolloutConfig
from newton_servo.rl.apg import actor_parameters, initial_actor, train_apg
from newton_servo.rl.diff_policy import PolicyRollout
from newton_servo.rl.train_config import TrainConfig

ELU = lambda z: np.where(z < 0, np.expm1(np.minimum(z, 0)), z)  # noqa: E731


def test_the_depth_height_and_center_pulls_are_in_the_loss_alone():
    """`depth_pull`, `height_pull`, `center_pull`: the window's rewards and terms are SPEC 4's as without them; its
    loss is theirs plus, summed over the steps and averaged over environments, depth_pull * visibility * |depth - d*|
    * dt (the cue's depth), height_pull * (squared height outside the safe band) * dt, with drones lifted out of the
    band, and center_pull * visibility * |(u, v)| * dt; each pull alone adds its own share."""
    n, T, depth_pull, height_pull, center_pull = 8, 12, 0.7, 5.0, 1.3
    params = actor_parameters(initial_actor(TrainConfig()))
    cfg = EnvConfig(num_envs=n)

    def window(dw: float, hw: float, cw: float):
        rollout = PolicyRollout(cfg, RolloutConfig(num_envs=n, horizon=T, depth_pull=dw, height_pull=hw,
                                                   center_pull=cw), (64, 64), "elu")
        rollout.set_parameters(params)
        rollout.start(6)
        q = rollout.states[0].body_q.numpy().reshape(n, -1, 7)
        q[::2, rollout.servo.drone_body, 2] += 1.8  # half the drones start high, some above the band
        rollout.set_initial(q.reshape(-1, 7), rollout.states[0].body_qd.numpy())
        rollout.forward()
        cues = np.stack([rollout.cue[t + 1].numpy().astype(np.float64) for t in range(T)])  # (T, n, 4)
        heights = np.stack([rollout.body[t + 1]["pos_w"].numpy()[:, 2].astype(np.float64) for t in range(T)])
        return (float(rollout.loss.numpy()[0]), rollout.terms.numpy().copy(),
                np.stack([r.numpy() for r in rollout.rewards]), cues, heights)

    base, pulled = window(0.0, 0.0, 0.0), window(depth_pull, height_pull, center_pull)
    np.testing.assert_array_equal(base[1], pulled[1])
    np.testing.assert_array_equal(base[2], pulled[2])
    cues, heights, dt, r = base[3], base[4], cfg.sim.policy_dt_s, cfg.reward
    err = cues[..., 2] * cfg.perception.depth_range_m - r.desired_depth_m
    depth = (depth_pull * cues[..., 3] * np.sqrt(err ** 2 + 1e-4) * dt).sum(axis=0).mean()
    out = np.maximum(r.safe_height_min_m - heights, 0.0) ** 2 + np.maximum(heights - r.safe_height_max_m, 0.0) ** 2
    height = (height_pull * out * dt).sum(axis=0).mean()
    offset = np.sqrt(cues[..., 0] ** 2 + cues[..., 1] ** 2 + 1e-6)
    center = (center_pull * cues[..., 3] * offset * dt).sum(axis=0).mean()
    assert depth > 1e-3 and height > 1e-3 and center > 1e-3  # off the set distance and centre, some above the band
    assert pulled[0] - base[0] == pytest.approx(depth + height + center, rel=1e-4)
    assert window(0.0, 0.0, center_pull)[0] - base[0] == pytest.approx(center, rel=1e-4)


def test_exploration_adds_each_window_its_own_gaussian_to_the_actors_mean():
    """With `exploration_std` each step's action is the actor's output on that step's observation (NumPy's MLP) plus
    the window's drawn noise, of the std asked; the next window draws anew, and a start from the same seed draws the
    same again; a rollout without exploration acts with the mean."""
    n, T, std = 16, 8, 0.3
    params = actor_parameters(initial_actor(TrainConfig()))
    rng = np.random.default_rng(1)
    params = [p + 0.1 * rng.normal(size=p.shape).astype(np.float32) for p in params]
    W0, b0, W1, b1, W2, b2 = (p.astype(np.float64) for p in params)
    elu = ELU

    def mean(obs):
        return elu(elu(obs @ W0.T + b0) @ W1.T + b1) @ W2.T + b2

    def window(rollout):
        rollout.record()
        return [(rollout.obs[t].numpy().astype(np.float64), rollout.actions_taken(t)) for t in range(T)], \
            rollout.noise.numpy().copy()

    rollout = PolicyRollout(EnvConfig(num_envs=n), RolloutConfig(num_envs=n, horizon=T), (64, 64), "elu",
                            exploration_std=std)
    rollout.set_parameters(params)
    rollout.start(4)
    first, noise = window(rollout)
    for t, (obs, act) in enumerate(first):
        np.testing.assert_allclose(act, mean(obs) + noise[t], atol=1e-4)
    assert abs(noise.std() - std) < 0.03 and abs(noise.mean()) < 0.03  # 512 draws
    rollout.advance()
    _, noise2 = window(rollout)
    assert not np.allclose(noise, noise2)
    rollout.start(4)
    np.testing.assert_array_equal(rollout.noise.numpy(), noise)
    plain = PolicyRollout(EnvConfig(num_envs=n), RolloutConfig(num_envs=n, horizon=T), (64, 64), "elu")
    plain.set_parameters(params)
    plain.start(4)
    for obs, act in window(plain)[0]:
        np.testing.assert_allclose(act, mean(obs), atol=1e-4)


def test_the_curriculum_moves_the_episodes_drawn_and_the_best_policy_comes_from_its_hard_end(tmp_path):
    """`set_task`: resets draw targets within the task's ranges (the Visual curriculum's easy end: at most 2 m ahead,
    0.2 m aside); with `apg.curriculum` a run's windows ramp p from 0 to 1 over `ramp_fraction` of its iterations,
    the resets follow it, and `policy_selection = 'best'` picks a window on the hard end."""
    from newton_servo.rl.curriculum import CurriculumConfig, task_params

    n = 256
    rollout = PolicyRollout(EnvConfig(num_envs=n), RolloutConfig(num_envs=n, horizon=4), (64, 64), "elu")

    def distances(p: float) -> np.ndarray:
        rollout.set_task(task_params(CurriculumConfig(), p))
        rollout.start(2)
        q = rollout.states[0].body_q.numpy().reshape(n, -1, 7)
        return np.linalg.norm(rollout.target_pos_w.numpy() - q[:, rollout.servo.drone_body, :3], axis=1)

    easy, hard = distances(0.0), distances(1.0)
    assert easy.max() <= np.sqrt(2.0 ** 2 + 0.2 ** 2 + 0.1 ** 2) + 1e-3
    assert hard.max() > 3.5  # the final task's targets reach 5 m
    cfg = apply_overrides(TrainConfig(), {"algorithm": "shac", "env.num_envs": 8, "apg.horizon": 4, "iterations": 10,
                                          "save_interval": 10**6, "apg.curriculum": True, "apg.critic_warmup": 1,
                                          "policy_selection": "best", "selection_window": 2,
                                          "curriculum.ramp_fraction": 0.5})
    result = train_apg(cfg, tmp_path / "run", quiet=True)
    ramp = [h["progress"] for h in result.history]
    assert ramp[0] == 0.0 and ramp[-1] == 1.0 and ramp == sorted(ramp)
    # the ramp: after window k of 10, p = (k / 10) / 0.5 for the episodes drawn from then on
    np.testing.assert_allclose(ramp, [0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.0, 1.0, 1.0, 1.0])
    chosen = torch.load(tmp_path / "run" / "model_best.pt", weights_only=False)["infos"]["newton_servo"]["selection"]
    assert all(h["progress"] == 1.0 for h in result.history[chosen["iteration"] - 2:chosen["iteration"]])


def test_a_time_limited_run_stops_before_a_window_would_cross_the_limit(tmp_path):
    """`apg.time_limit_s`: a run stops after the window past which another at its pace would end past the limit (a
    60 s run at 0.3 s a window stops at 59.8 s, not at 60.1 s), and a short run stops near its limit."""
    from newton_servo.rl.apg import _out_of_time

    assert _out_of_time(60.0, 59.8, 0.3) and not _out_of_time(60.0, 59.6, 0.3) and not _out_of_time(0.0, 1e9, 1.0)
    cfg = apply_overrides(TrainConfig(), {"algorithm": "apg", "env.num_envs": 8, "apg.horizon": 4, "iterations": 10**5,
                                          "save_interval": 10**6, "apg.time_limit_s": 1.5})
    result = train_apg(cfg, tmp_path / "run", quiet=True)
    assert 1 < result.iterations < 10**5
    assert result.history[-1]["wall_s"] <= 1.5 + 0.2  # (a window slower than the one before may overrun by its excess)
