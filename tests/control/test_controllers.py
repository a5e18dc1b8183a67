"""The classical 2D and 3D visual-servo controllers against hand-computed values (SPEC 6)."""

from __future__ import annotations

import pytest
import torch

from newton_servo.control.controllers import ClassicalServo, ServoGains

GAINS = ServoGains(kp_u=0.1, kd_u=0.01, kd_wz=0.02, kp_v=1.5, kd_v=0.2, kd_vz=0.4, kp_r=0.6, kd_r=0.05, kp_p=0.7,
                   kd_p=0.04, kp_d=0.3, kd_d=0.5)


def controller(depth: bool, n: int = 1) -> ClassicalServo:
    return ClassicalServo(GAINS, depth=depth, num_envs=n, thrust_to_weight=1.9, desired_depth_norm=0.4, policy_dt_s=0.02)


def obs_row(v_b=(0, 0, 0), w_b=(0, 0, 0), g_b=(0, 0, -1), cue=(0, 0, 0)):
    return torch.tensor([[*v_b, *w_b, *g_b, *cue]], dtype=torch.float32)


def test_each_term_against_hand_values():
    c = controller(depth=True)
    o1 = obs_row(v_b=(0.1, 0.2, 0.3), w_b=(0.4, 0.5, 0.6), g_b=(0.05, -0.1, -0.99), cue=(0.1, -0.2, 0.5))
    a = c(o1)[0]
    hover = 2 / 1.9 - 1
    # first step: no previous cue, derivatives are zero
    assert a[3] == pytest.approx(-1 * (0.1 * 0.1) - 0.02 * 0.6, abs=1e-6)  # a_tz = s_u Kp_u u - Kd_wz w_z
    assert a[0] == pytest.approx(hover + -1 * (1.5 * -0.2) - 0.4 * 0.3, abs=1e-6)  # a_T
    assert a[1] == pytest.approx(1 * 0.6 * -0.1 - 0.05 * 0.4, abs=1e-6)  # a_tx = s_r Kp_r g_y - Kd_r w_x
    e_d = 0.5 - 0.4
    assert a[2] == pytest.approx(-1 * 0.7 * 0.05 - 0.04 * 0.5 + 1 * 0.3 * e_d, abs=1e-6)  # a_ty with a_vis_p
    o2 = obs_row(v_b=(0.1, 0.2, 0.3), w_b=(0.4, 0.5, 0.6), g_b=(0.05, -0.1, -0.99), cue=(0.12, -0.18, 0.52))
    a2 = c(o2)[0]
    du, dv, de = 0.02 / 0.02, 0.02 / 0.02, 0.02 / 0.02  # finite differences over the policy dt
    assert a2[3] == pytest.approx(-(0.1 * 0.12 + 0.01 * du) - 0.02 * 0.6, abs=1e-5)
    assert a2[0] == pytest.approx(hover - (1.5 * -0.18 + 0.2 * dv) - 0.4 * 0.3, abs=1e-5)
    assert a2[2] == pytest.approx(-0.7 * 0.05 - 0.04 * 0.5 + 0.3 * (0.52 - 0.4) + 0.5 * de, abs=1e-5)


def test_2d_has_no_depth_term():
    o = obs_row(cue=(0.0, 0.0, 0.9))
    assert controller(depth=False)(o)[0, 2] == pytest.approx(0.0, abs=1e-7)
    assert controller(depth=True)(o)[0, 2] == pytest.approx(0.3 * 0.5, abs=1e-6)


def test_visibility_gating_keeps_only_inner_terms():
    c = controller(depth=True)
    c(obs_row(cue=(0.3, 0.2, 0.9)))
    a = c(obs_row(v_b=(0, 0, 0.3), w_b=(0.4, 0.5, 0.6), g_b=(0.05, -0.1, -0.99), cue=(0, 0, 0)))[0]
    hover = 2 / 1.9 - 1
    assert a[3] == pytest.approx(-0.02 * 0.6, abs=1e-6)
    assert a[0] == pytest.approx(hover - 0.4 * 0.3, abs=1e-6)
    assert a[2] == pytest.approx(-0.7 * 0.05 - 0.04 * 0.5, abs=1e-6)
    # the derivative memory restarts: the next visible step has zero derivative
    a = c(obs_row(cue=(0.1, 0.0, 0.4)))[0]
    assert a[3] == pytest.approx(-0.1 * 0.1, abs=1e-6)


def test_commands_are_clipped():
    c = controller(depth=True)
    a = c(obs_row(v_b=(0, 0, -100), w_b=(100, 100, -100), cue=(0.5, 0.5, 1.0)))[0]
    assert a.abs().max() <= 1.0 + 1e-7 and a[0] == 1.0 and a[1] == -1.0
