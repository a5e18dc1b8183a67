"""Physics against analytic values: hover, free fall, a pure moment (SPEC 1, 3)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import make_env

CALM = {"reset.lin_vel_range_mps": 0.0, "reset.yaw_range_rad": 0.0, "task.smoothing_alpha": 0.0}


def drone_state(env):
    q = env.states[0].body_q.numpy()[env.servo.drone_body :: env.servo.bodies_per_world]
    qd = env.states[0].body_qd.numpy()[env.servo.drone_body :: env.servo.bodies_per_world]
    return q, qd


@pytest.mark.parametrize("solver", ["xpbd", "semi_implicit"])
def test_hover_holds_altitude(device, solver):
    env = make_env(2, device, **CALM, **{"sim.solver": solver})
    z0 = drone_state(env)[0][:, 2].copy()
    a = torch.zeros(2, 4, device=device)
    a[:, 0] = env.hover_action  # a_T = 2 / rho - 1 gives thrust = m g
    for _ in range(50):  # 1 s at 50 Hz
        env.step(a)
    q, qd = drone_state(env)
    assert np.abs(q[:, 2] - z0).max() < 0.01
    assert np.abs(qd).max() < 1e-3


@pytest.mark.parametrize("solver", ["xpbd", "semi_implicit"])
def test_free_fall_matches_gravity(device, solver):
    env = make_env(1, device, **CALM, **{"sim.solver": solver})
    z0 = float(drone_state(env)[0][0, 2])
    a = torch.zeros(1, 4, device=device)
    a[:, 0] = -1.0  # thrust = rho m g (a_T + 1) / 2 = 0
    steps = 25  # 0.5 s: 50 substeps of 0.01 s
    for _ in range(steps):
        env.step(a)
    q, qd = drone_state(env)
    n, dt, g = steps * env.cfg.sim.decimation, env.cfg.sim.physics_dt_s, env.servo.gravity_mps2
    t = n * dt
    assert qd[0, 2] == pytest.approx(-g * t, rel=1e-5)  # v = -g t exactly
    # semi-implicit Euler: z_n = z0 - g dt^2 n (n + 1) / 2, within dt g t / 2 of z0 - g t^2 / 2
    assert q[0, 2] == pytest.approx(z0 - g * dt * dt * n * (n + 1) / 2, abs=1e-5)
    assert abs(q[0, 2] - (z0 - 0.5 * g * t * t)) <= 0.5 * g * dt * t + 1e-6


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("solver", ["xpbd", "semi_implicit"])
def test_pure_moment_gives_tau_over_inertia(device, solver, axis):
    env = make_env(1, device, **CALM, **{"sim.solver": solver})
    a = torch.zeros(1, 4, device=device)
    a[:, 0] = env.hover_action
    a[0, 1 + axis] = 0.5
    env.step(a)
    tau = env.cfg.task.moment_scale_nm * 0.5
    inertia = env.servo.inertia_kg_m2[axis, axis]
    t = env.cfg.sim.policy_dt_s
    w_b = env.body["ang_vel_b"].numpy()[0]
    assert w_b[axis] == pytest.approx(tau / inertia * t, rel=1e-4)  # omega = (tau / I) t from rest
    others = [k for k in range(3) if k != axis]
    assert np.abs(w_b[others]).max() < 1e-6 * abs(w_b[axis]) + 1e-9


def test_action_limit_and_smoothing(device):
    env = make_env(1, device, **{"task.action_limit": 0.35, "task.smoothing_alpha": 0.5})
    a = torch.tensor([[1.0, -2.0, 0.2, 0.0]], device=device)
    env.step(a)
    first = env.smoothed.numpy()[0].copy()
    expected = 0.5 * np.clip(a.cpu().numpy()[0], -0.35, 0.35)  # a~_0 = alpha 0 + (1 - alpha) a
    assert first == pytest.approx(expected, abs=1e-6)
    env.step(a)
    assert env.smoothed.numpy()[0] == pytest.approx(0.5 * expected + 0.5 * np.clip(a.cpu().numpy()[0], -0.35, 0.35), abs=1e-6)
    w = env.wrench_b.numpy()[0]
    rho_mg = env.servo.scene.thrust_to_weight * env.servo.mass_kg * env.servo.gravity_mps2
    s = env.smoothed.numpy()[0]
    assert w[2] == pytest.approx(rho_mg * (s[0] + 1.0) / 2.0, rel=1e-5)  # thrust along body z
    assert w[3:] == pytest.approx(0.003 * s[1:], rel=1e-5)  # body moments m a~_tau
