"""Flight realism in the differentiable rollout (issue 29): the rotors' gradient against finite differences, the
crazyflie preset's policy gradient against finite differences (with an action latency too), the sensed cue and the
acting action against the environment's rules over windows that continue their episodes, the noise's statistics,
the randomised vehicles, and what is refused."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from newton_servo.config import EnvConfig, replace
from newton_servo.config.presets import PRESETS, with_realism
from newton_servo.control.diff_realism import realism_on, unsupported_realism
from newton_servo.control.diff_rollout import RolloutConfig
from newton_servo.kernels.actuators import launch_apply_vehicle_wrench, launch_mix_rotors, vehicle_params_array
from newton_servo.rl.apg import actor_parameters, apg_supported, initial_actor
from newton_servo.rl.diff_policy import PolicyRollout
from newton_servo.rl.train_config import TrainConfig
from newton_servo.runio import RunError


def _vehicle(n):
    return vehicle_params_array(n, "cpu", rotor_max_thrust_n=0.13, arm_length_m=0.046, torque_to_thrust_m=0.006,
                                tau_rise_s=0.03, tau_fall_s=0.05, drag_linear_n_s_m=0.01, drag_quadratic_n_s2_m2=0.0,
                                thrust_scale=1.0, moment_scale=1.0)


@pytest.mark.parametrize("thrust", [0.05, 0.085])
def test_the_rotors_gradient_matches_finite_differences(thrust):
    """The mixer, then one lagged substep (rotors below their commands, rising, or above them, falling), of commands
    that every rotor can follow: the tape's gradient of a random
    weighting of the rotors' new thrusts and the body force, with respect to the wrench and the old thrusts, equals
    central differences (the mixer's clamps once doubled it, written as a loop assigning a vector in place)."""
    n, rng = 4, np.random.default_rng(0)
    vehicle = _vehicle(n)
    w0 = np.zeros((n, 6), np.float32)
    w0[:, 2] = 0.26 + 0.02 * rng.normal(size=n)
    w0[:, 3:5] = 4e-4 * rng.normal(size=(n, 2))
    w0[:, 5] = 2e-5 * rng.normal(size=n)
    x0 = (thrust + 0.002 * rng.normal(size=(n, 4))).astype(np.float32)
    seed_f, seed_x = rng.normal(size=(n, 6)).astype(np.float32), rng.normal(size=(n, 4)).astype(np.float32)
    q = np.tile(np.array([0, 0, 1, 0, 0, 0, 1], np.float32), (n, 1))

    def run(w, x, tape=None):
        class S:  # a state's arrays, as the launcher reads them
            body_q = wp.array(q, dtype=wp.transform)
            body_qd = wp.zeros(n, dtype=wp.spatial_vector)
            body_f = wp.zeros(n, dtype=wp.spatial_vector, requires_grad=True)
        wa = wp.array(w, dtype=wp.spatial_vector, requires_grad=True)
        xa, cmd, out = wp.array(x, requires_grad=True), *(wp.zeros((n, 4), requires_grad=True) for _ in range(2))
        wind = wp.zeros(n, dtype=wp.vec3)
        if tape is not None:
            tape.__enter__()
        launch_mix_rotors(wa, vehicle, cmd)
        launch_apply_vehicle_wrench(S, wa, cmd, vehicle, wind, True, 0.01, 1, 0, xa, out)
        if tape is not None:
            tape.__exit__(None, None, None)
        value = float((S.body_f.numpy() * seed_f).sum() + (out.numpy() * seed_x).sum())
        return value, wa, xa, S.body_f, out

    tape = wp.Tape()
    _, wa, xa, body_f, out = run(w0, x0, tape)
    tape.backward(grads={body_f: wp.array(seed_f, dtype=wp.spatial_vector), out: wp.array(seed_x)})
    gw, gx = wa.grad.numpy(), xa.grad.numpy()
    for j, eps in ((2, 1e-3), (3, 1e-5), (4, 1e-5), (5, 1e-6)):
        d = np.zeros_like(w0)
        d[:, j] = eps
        fd = (run(w0 + d, x0)[0] - run(w0 - d, x0)[0]) / (2 * eps)
        assert gw[:, j].sum() == pytest.approx(fd, rel=2e-2, abs=1e-3)
    d = np.full_like(x0, 1e-3)
    fd = (run(w0, x0 + d)[0] - run(w0, x0 - d)[0]) / 2e-3
    assert gx.sum() == pytest.approx(fd, rel=2e-2)


def _policy_rollout(cfg: EnvConfig, n: int, horizon: int) -> tuple[PolicyRollout, list[np.ndarray]]:
    rollout = PolicyRollout(cfg, RolloutConfig(num_envs=n, horizon=horizon), (64, 64), "elu")
    rng = np.random.default_rng(0)
    params = [p + 0.05 * rng.normal(size=p.shape).astype(np.float32)
              for p in actor_parameters(initial_actor(TrainConfig()))]
    return rollout, params


@pytest.mark.parametrize("latency", [0, 2])
def test_the_crazyflie_policy_gradient_matches_finite_differences(latency):
    """16 steps of 8 environments under the whole crazyflie preset (rotors, lag, drag, wind, cue latency, camera
    rate, sensor noise, randomised vehicles), and with action and proprioception latencies of 2 steps: the tape's
    directional derivative along 4 random unit directions of the actor's parameters equals the central difference
    (the window's draws are fixed by its seed)."""
    cfg = replace(with_realism(EnvConfig(num_envs=8), "crazyflie"),
                  **{"timing.action_latency_steps": latency, "timing.proprio_latency_steps": latency})
    rollout, p0 = _policy_rollout(cfg, 8, 16)
    rng = np.random.default_rng(1)

    def loss(params):
        rollout.start(3)
        rollout.set_parameters(params)
        rollout.forward()
        return float(rollout.loss.numpy()[0])

    rollout.start(3)
    rollout.set_parameters(p0)
    tape = rollout.record()
    tape.backward(loss=rollout.loss)
    grads = rollout.parameter_grads()
    tape.zero()
    for _ in range(4):
        d = [rng.normal(size=p.shape).astype(np.float32) for p in p0]
        norm = np.sqrt(sum(float((x ** 2).sum()) for x in d))
        d = [x / norm for x in d]
        analytic = sum(float((g * x).sum()) for g, x in zip(grads, d, strict=True))
        fd = (loss([p + 1e-2 * x for p, x in zip(p0, d, strict=True)])
              - loss([p - 1e-2 * x for p, x in zip(p0, d, strict=True)])) / 2e-2
        assert analytic == pytest.approx(fd, rel=5e-2, abs=2e-3)


def _episode_steps(cfg, n: int = 6, horizon: int = 8, windows: int = 5):
    """Fly `windows` windows of `horizon` steps that continue their episodes (re-drawing those that end); after each
    window's forward pass, yield (rollout, t, env, k, seen) for every step t and environment: k its episode step,
    `seen` a dict in which the caller keeps what it saw under (env, k) (an environment's entries go when its episode
    ends)."""
    rollout, params = _policy_rollout(cfg, n, horizon)
    rollout.start(5)
    rollout.set_parameters(params)
    seen, lengths = {}, rollout.episode_length.copy()
    for _ in range(windows):
        rollout.forward()
        for t in range(horizon):
            for env in range(n):
                yield rollout, t, env, int(lengths[env]) + t, seen
        done = rollout.advance()
        for key in [key for key in seen if done[key[0]]]:  # a new episode: forget the old one's
            del seen[key]
        lengths = rollout.episode_length.copy()


def test_the_sensed_cue_follows_the_environments_latency_and_camera_rate():
    """Cue latency 2, a frame every 3 steps, windows of 8 that continue their episodes: every observed cue is the
    true cue of step f(k) = max(0, 3 floor((k - 2) / 3)) of its episode (the environment's held-and-delayed rule),
    across window boundaries and after resets."""
    cfg = replace(EnvConfig(num_envs=6), **{"timing.cue_latency_steps": 2, "timing.camera_period_steps": 3})
    checked = 0
    for rollout, t, env, k, true in _episode_steps(cfg):
        true[(env, k)] = rollout.cue[t].numpy()[env].copy()  # (numpy() of a CPU array is a view of it)
        src = true[(env, max(0, 3 * ((k - 2) // 3)))]
        np.testing.assert_allclose(rollout.obs[t].numpy()[env, 9:12], src[3] * src[:3], atol=1e-6)
        checked += 1
    assert checked == 5 * 8 * 6


def test_the_acting_action_follows_the_environments_action_latency():
    """Action latency 3, windows of 8 that continue their episodes: the action that acts at episode step k is the
    actor's raw action of step k - 3 of the same episode (from the window before across a boundary), and 0 for the
    first 3 steps of an episode (the environment's action ring), after resets too."""
    cfg = replace(EnvConfig(num_envs=6), **{"timing.action_latency_steps": 3})
    checked, zeros = 0, 0
    for rollout, t, env, k, raw in _episode_steps(cfg):
        raw[(env, k)] = rollout.mlp.outputs[t].numpy()[env].copy()
        want = raw[(env, k - 3)] if k >= 3 else np.zeros(4, np.float32)
        np.testing.assert_array_equal(rollout.realism.delayed_actions[t].numpy()[env], want)
        checked += 1
        zeros += k < 3
    assert checked == 5 * 8 * 6 and zeros >= 6 * 3  # every episode's first steps were checked


def test_the_sensed_body_state_follows_the_environments_proprioception_latency():
    """Proprioception latency 2, windows of 8 that continue their episodes: the observed body velocity, rates and
    gravity at episode step k are the true ones of step max(0, k - 2) of the same episode (the environment's ring,
    filled with the reset state), across window boundaries and after resets."""
    cfg = replace(EnvConfig(num_envs=6), **{"timing.proprio_latency_steps": 2})
    checked = 0
    for rollout, t, env, k, true in _episode_steps(cfg):
        b = rollout.body[t]
        true[(env, k)] = np.concatenate([b[f].numpy()[env] for f in ("lin_vel_b", "ang_vel_b", "gravity_b")])
        np.testing.assert_allclose(rollout.obs[t].numpy()[env, 0:9], true[(env, max(0, k - 2))], atol=1e-6)
        checked += 1
    assert checked == 5 * 8 * 6


def test_sensor_noise_has_the_configured_spread_and_the_bias_walks():
    """Velocity and gyro noise of the configured std about the true values (the bias off); with only a bias walk,
    the gyro's error after k steps of a fresh episode has a spread of sigma_b sqrt(k)."""
    n, T = 512, 32
    cfg = replace(EnvConfig(num_envs=n), **{"sensors.velocity_noise_std_mps": 0.05,
                                            "sensors.gyro_noise_std_rad_s": 0.02})
    rollout, params = _policy_rollout(cfg, n, T)
    rollout.start(0)
    rollout.set_parameters(params)
    rollout.forward()
    obs, body = rollout.obs[5].numpy(), rollout.body[5]
    assert np.std(obs[:, 0:3] - body["lin_vel_b"].numpy()) == pytest.approx(0.05, rel=0.08)
    assert np.std(obs[:, 3:6] - body["ang_vel_b"].numpy()) == pytest.approx(0.02, rel=0.08)
    walk = replace(EnvConfig(num_envs=n), **{"sensors.gyro_bias_walk_std_rad_s": 1e-3})
    rollout, params = _policy_rollout(walk, n, T)
    rollout.start(0)
    rollout.set_parameters(params)
    rollout.forward()
    for k in (1, 16, 31):
        err = rollout.obs[k].numpy()[:, 3:6] - rollout.body[k]["ang_vel_b"].numpy()
        assert np.std(err) == pytest.approx(1e-3 * np.sqrt(k), rel=0.12)
    assert np.abs(rollout.obs[0].numpy()[:, 3:6] - rollout.body[0]["ang_vel_b"].numpy()).max() < 1e-7


def test_each_episode_flies_a_randomised_vehicle():
    """The crazyflie preset's draws land in their ranges, differ between environments, set the model's masses,
    and are drawn again for the environments a window's end re-drew, not for the others."""
    cfg = with_realism(EnvConfig(num_envs=16), "crazyflie")
    rollout, params = _policy_rollout(cfg, 16, 8)
    rollout.start(0)
    r = rollout.realism.env_realism
    scales = r.scales.numpy().copy()
    assert 0.9 <= scales[:, 0].min() and scales[:, 0].max() <= 1.1 and np.ptp(scales[:, 0]) > 0.02
    mass = rollout.model.body_mass.numpy().reshape(16, -1)[:, rollout.servo.drone_body]
    np.testing.assert_allclose(mass, rollout.servo.mass_kg * scales[:, 0], rtol=1e-5)
    rollout.set_parameters(params)
    rollout.episode_length[:8] = cfg.sim.max_episode_steps - 8  # these end with the next window
    rollout.forward()
    done = rollout.advance()
    assert done[:8].all()
    after = r.scales.numpy()
    assert (after[:8] != scales[:8]).any(axis=1).all()
    np.testing.assert_array_equal(after[~done], scales[~done])


def test_what_the_differentiable_model_does_not_carry_is_refused():
    cfg = TrainConfig(algorithm="apg")
    ideal = cfg.env
    assert not realism_on(ideal) and unsupported_realism(ideal) == []
    crazyflie = with_realism(ideal, "crazyflie")
    assert realism_on(crazyflie) and unsupported_realism(crazyflie) == []
    apg_supported(TrainConfig(env=crazyflie, algorithm="apg"))
    latent = replace(crazyflie, **{"timing.action_latency_steps": 1, "timing.proprio_latency_steps": 2})
    apg_supported(TrainConfig(env=latent, algorithm="apg"))
    for field, value in (("randomization.focal_scale", (0.9, 1.1)), ("randomization.camera_pitch_deg", (-2.0, 2.0))):
        bad = replace(crazyflie, **{field: value})
        with pytest.raises(RunError, match=field):
            apg_supported(TrainConfig(env=bad, algorithm="apg"))
    assert set(PRESETS["crazyflie"]) - {"scene.usd_path"}  # the preset is more than a scene
