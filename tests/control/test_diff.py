"""Gradients through the servo simulation: solver backward, tape vs finite differences, the analytic cue."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

import newton

from conftest import make_env, random_in_frame_targets
from newton_servo.config import EnvConfig
from newton_servo.control.diff_rollout import DiffRollout, RolloutConfig
from newton_servo.kernels.diff import compute_servo_action
from newton_servo.control.tuning import gains_to_vector
from newton_servo.control.agents import load_gains
from reference import GRADIENT_GAINS


def central_fd(f, x, i, eps):
    xp, xm = x.copy(), x.copy()
    xp.flat[i] += eps
    xm.flat[i] -= eps
    return (f(xp) - f(xm)) / (2 * eps)


def test_xpbd_backward_matches_finite_differences_for_a_free_body():
    b = newton.ModelBuilder()
    body = b.add_body(mass=0.027, inertia=wp.mat33(1.4e-5, 0, 0, 0, 1.4e-5, 0, 0, 0, 2.17e-5))
    assert body == 0
    model = b.finalize(device="cpu", requires_grad=True)
    solver = newton.solvers.SolverXPBD(model, iterations=1)
    steps = 30
    wrench = np.array([0.1, -0.05, 0.3, 2e-4, -1e-4, 3e-4], dtype=np.float32)

    def final_pos(qd0, tape=None):
        states = [model.state(requires_grad=True) for _ in range(steps + 1)]
        states[0].body_qd.assign(qd0.reshape(1, 6).astype(np.float32))
        out = wp.zeros(1, dtype=float, requires_grad=True)
        with (tape or _NullTape()):
            for k in range(steps):
                states[k].body_f.assign(wrench.reshape(1, 6))
                solver.step(states[k], states[k + 1], None, None, 0.01)
            wp.launch(_pos_objective, dim=1, inputs=[states[-1].body_q], outputs=[out])
        return out, states

    qd0 = np.array([0.2, -0.1, 0.05, 1.0, -2.0, 0.5])
    tape = wp.Tape()
    out, states = final_pos(qd0, tape)
    tape.backward(loss=out)
    grad = states[0].body_qd.grad.numpy()[0].astype(np.float64)
    f = lambda x: float(final_pos(x)[0].numpy()[0])  # noqa: E731
    fd = np.array([central_fd(f, qd0, i, 1e-2) for i in range(6)])
    np.testing.assert_allclose(grad, fd, rtol=1e-2, atol=1e-4)


@wp.kernel
def _pos_objective(q: wp.array[wp.transform], out: wp.array[float]):
    p = wp.transform_get_translation(q[0])
    r = wp.transform_get_rotation(q[0])
    out[0] = p[0] + 2.0 * p[1] + 3.0 * p[2] + r[0] - r[1]


class _NullTape:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False


@pytest.fixture(scope="module")
def rollout():
    r = DiffRollout(EnvConfig(), RolloutConfig(num_envs=6, horizon=40))
    r.reset(seed=3)
    return r


@pytest.mark.parametrize("horizon", [10, 40])
def test_tape_gradient_of_gains_matches_finite_differences(rollout, horizon):
    q0, qd0 = rollout.states[0].body_q.numpy().copy(), rollout.states[0].body_qd.numpy().copy()
    g = np.array(list(GRADIENT_GAINS.values()))  # fixed gains (a tuning of 288d4aa), whatever the gains file holds
    _, grad, _ = rollout.gradient(g, horizon)

    def f(x):
        rollout.set_initial(q0, qd0)
        return rollout.loss_at(x, horizon)

    big = np.abs(grad) > 0.05 * np.abs(grad).max()
    assert big.sum() >= 5
    for i in np.nonzero(big)[0]:
        fd = central_fd(f, g, i, 1e-2 * g[i])
        assert abs(grad[i] - fd) <= 1e-2 * abs(fd) + 1e-4, (i, grad[i], fd)


def test_tape_gradient_of_initial_state_matches_finite_differences(rollout):
    q0, qd0 = rollout.states[0].body_q.numpy().copy(), rollout.states[0].body_qd.numpy().copy()
    g = gains_to_vector(load_gains("classical3d"))
    rollout.set_initial(q0, qd0)
    _, _, ds = rollout.gradient(g, 20)
    drone = rollout.servo.drone_body  # env 0's drone: its height and forward velocity
    checks = [("body_q", drone * 7 + 2, q0), ("body_qd", drone * 6 + 0, qd0)]
    for name, flat, base in checks:
        def f(x, name=name):
            if name == "body_q":
                rollout.set_initial(x.reshape(q0.shape), qd0)
            else:
                rollout.set_initial(q0, x.reshape(qd0.shape))
            return rollout.loss_at(g, 20)

        fd = central_fd(f, base.copy(), flat, 1e-2)
        tape = ds[name].flat[flat]
        assert abs(tape - fd) <= 1e-2 * abs(fd) + 1e-4, (name, tape, fd)


def test_analytic_cue_matches_rasterised_cue():
    rng = np.random.default_rng(4)
    n = 32
    rel = random_in_frame_targets(rng, n, margin_px=2.0)
    env = make_env(n)
    drone = np.tile([0.0, 0.0, 1.5], (n, 1))
    env.place(drone, drone + [0.06, 0.0, 0.0] + rel)
    raster = env.perception.cue.numpy()
    r = DiffRollout(EnvConfig(), RolloutConfig(num_envs=n, horizon=1))
    r.set_initial(env.states[0].body_q.numpy(), env.states[0].body_qd.numpy())
    r.observe(0)
    analytic = r.cue[0].numpy()
    assert np.abs((analytic[:, 0] - raster[:, 0]) * 64).max() < 1.5  # px
    assert np.abs((analytic[:, 1] - raster[:, 1]) * 48).max() < 1.5
    assert np.abs((analytic[:, 2] - raster[:, 2]) * 5.0).max() < 0.05  # m
    assert analytic[:, 3].min() > 0.5


def test_a_few_adam_steps_lower_the_loss():
    from newton_servo.control.diff_tuning import GradConfig, gradient_tune, naive_gains

    res = gradient_tune("classical3d", EnvConfig(), GradConfig(steps=6, num_envs=8, horizon=40, lr=0.1,
                                                               resample=False), start=naive_gains(), progress=None)
    losses = [h["loss"] for h in res["history"]]
    assert losses[-1] < losses[0] - 0.01


@pytest.mark.parametrize("depth", [False, True])
def test_servo_kernel_is_the_evaluated_classical_law_where_the_target_is_visible(depth):
    """The tape's Warp servo law (soft gate) and the evaluated torch law (hard gate) agree at visibility 1."""
    import torch

    from newton_servo.control.controllers import GAIN_NAMES, ClassicalServo, ServoGains

    n, dt, a_hover, desired = 64, 0.02, 2.0 / 1.9 - 1.0, 0.4
    rng = np.random.default_rng(3)
    gains = ServoGains(**{k: float(v) for k, v in zip(GAIN_NAMES, rng.uniform(0.1, 1.0, len(GAIN_NAMES)))})
    obs0, obs1 = (rng.uniform(-0.4, 0.4, (n, 12)).astype(np.float32) for _ in range(2))
    obs0[:, 11] = rng.uniform(0.1, 0.9, n)
    obs1[:, 9:12] = obs0[:, 9:12] + rng.normal(0.0, 0.004, (n, 3))  # the cue moves a little in one step
    law = ClassicalServo(gains, depth, n, thrust_to_weight=1.9, desired_depth_norm=desired, policy_dt_s=dt)
    law(torch.from_numpy(obs0))
    want = law(torch.from_numpy(obs1)).numpy()  # second step: finite-difference rates are on
    dev = "cpu"
    vec = lambda a: wp.array(a, dtype=wp.vec3, device=dev)  # noqa: E731
    cue = lambda o: wp.array(np.c_[o[:, 9:12], np.ones(n)].astype(np.float32), dtype=wp.vec4, device=dev)  # noqa: E731
    out = wp.zeros((n, 4), dtype=float, device=dev)
    g = gains
    wp.launch(compute_servo_action, dim=n,
              inputs=[vec(obs1[:, 0:3]), vec(obs1[:, 3:6]), vec(obs1[:, 6:9]), cue(obs1), cue(obs0), 1.0,
                      wp.array(gains_to_vector(g), dtype=float, device=dev), wp.vec4(g.s_u, g.s_v, g.s_r, g.s_p),
                      g.s_d, 1.0 if depth else 0.0, a_hover, desired, dt, g.thrust_limit, g.moment_limit],
              outputs=[out], device=dev)
    np.testing.assert_allclose(out.numpy(), want, rtol=1e-5, atol=1e-5)
    assert np.abs(want).max() > 0.1 and (np.abs(want) < g.moment_limit).mean() > 0.3  # not all clamped
