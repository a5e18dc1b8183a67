"""Normalised action -> collective thrust and body moments -> a world-frame wrench (SPEC 3).

    a      = clip(a_policy + noise, -a_max, a_max)
    a~_t   = alpha a~_{t-1} + (1 - alpha) a_t
    thrust = rho m g (a~_T + 1) / 2 along body z;  moments = m_scale a~_tau  [N, N m]
"""

from __future__ import annotations

import warp as wp

from newton_servo.kernels.params import RuntimeParams, TaskConsts


@wp.kernel
def process_actions(
    actions: wp.array2d[wp.float32],
    params: wp.array[RuntimeParams],
    consts: TaskConsts,
    rng_state: wp.array[wp.uint32],
    smoothed_in: wp.array2d[wp.float32],
    # outputs
    smoothed_out: wp.array2d[wp.float32],
    wrench_b: wp.array[wp.spatial_vector],
):
    """One thread per environment; `wrench_b` = (force_b, torque_b). The environment passes one array as
    both `smoothed_in` and `smoothed_out`; a differentiable rollout passes one per step."""
    env = wp.tid()
    p = params[0]
    rng = rng_state[env]
    a = wp.vec4()
    for k in range(4):
        x = actions[env, k]
        if p.action_noise_std > 0.0:
            x = x + p.action_noise_std * wp.randn(rng)
        if not wp.isfinite(x):
            x = 0.0
        x = wp.clamp(x, -p.action_limit, p.action_limit)
        s = p.smoothing_alpha * smoothed_in[env, k] + (1.0 - p.smoothing_alpha) * x
        smoothed_out[env, k] = s
        a[k] = s
    rng_state[env] = rng
    thrust = consts.max_thrust_n * 0.5 * (a[0] + 1.0)
    torque = p.moment_scale_nm * wp.vec3(a[1], a[2], a[3])
    wrench_b[env] = wp.spatial_vector(wp.vec3(0.0, 0.0, thrust), torque)


@wp.kernel
def apply_body_wrench(
    body_q: wp.array[wp.transform],
    wrench_b: wp.array[wp.spatial_vector],
    bodies_per_world: int,
    drone_body: int,
    # outputs
    body_f: wp.array[wp.spatial_vector],
):
    """Rotate each drone's body-frame wrench into the world frame and write it to `body_f`."""
    env = wp.tid()
    b = env * bodies_per_world + drone_body
    q = wp.transform_get_rotation(body_q[b])
    w = wrench_b[env]
    body_f[b] = wp.spatial_vector(wp.quat_rotate(q, wp.spatial_top(w)), wp.quat_rotate(q, wp.spatial_bottom(w)))


def launch_process_actions(actions, params, consts, rng_state, smoothed_in, smoothed_out, wrench_b):
    """Launcher of `process_actions`."""
    wp.launch(
        process_actions,
        dim=actions.shape[0],
        inputs=[actions, params, consts, rng_state, smoothed_in],
        outputs=[smoothed_out, wrench_b],
        device=actions.device,
    )


def launch_apply_body_wrench(state, wrench_b, bodies_per_world, drone_body):
    """Launcher of `apply_body_wrench` into `state.body_f` (solvers read the wrench from their input state)."""
    wp.launch(
        apply_body_wrench,
        dim=wrench_b.shape[0],
        inputs=[state.body_q, wrench_b, bodies_per_world, drone_body],
        outputs=[state.body_f],
        device=wrench_b.device,
    )
