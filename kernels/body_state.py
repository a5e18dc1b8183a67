"""Body-frame state of each drone from Newton's world-frame body state.

Newton: body_q = [p, q_xyzw], body_qd = [v, omega] in the world frame. The observation wants them in
the body frame: v_b = R^T v, omega_b = R^T omega, g_b = R^T (0, 0, -1).
"""

from __future__ import annotations

import warp as wp


@wp.func
def is_finite_transform(x: wp.transform) -> bool:
    ok = True
    for k in range(7):
        if not wp.isfinite(x[k]):
            ok = False
    return ok


@wp.kernel
def compute_body_state(
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
    bodies_per_world: int,
    drone_body: int,
    target_body: int,
    cam_mount_b: wp.transform,
    env_mask: wp.array[wp.int32],
    # outputs
    pos_w: wp.array[wp.vec3],
    lin_vel_b: wp.array[wp.vec3],
    ang_vel_b: wp.array[wp.vec3],
    gravity_b: wp.array[wp.vec3],
    target_pos_b: wp.array[wp.vec3],
    cam_xform_w: wp.array[wp.transform],
):
    """One thread per environment (only those set in `env_mask`, unless it is empty)."""
    env = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    b = env * bodies_per_world + drone_body
    X = body_q[b]
    qd = body_qd[b]
    q = wp.transform_get_rotation(X)
    p = wp.transform_get_translation(X)
    pos_w[env] = p
    lin_vel_b[env] = wp.quat_rotate_inv(q, wp.spatial_top(qd))
    ang_vel_b[env] = wp.quat_rotate_inv(q, wp.spatial_bottom(qd))
    gravity_b[env] = wp.quat_rotate_inv(q, wp.vec3(0.0, 0.0, -1.0))
    t = wp.transform_get_translation(body_q[env * bodies_per_world + target_body])
    target_pos_b[env] = wp.quat_rotate_inv(q, t - p)
    cam_xform_w[env] = wp.transform_multiply(X, cam_mount_b)


def launch_compute_body_state(state, bodies_per_world, drone_body, target_body, cam_mount_b, env_mask, out):
    """Launcher of `compute_body_state`; `out` holds the output arrays by name, an empty mask means all."""
    wp.launch(
        compute_body_state,
        dim=out["pos_w"].shape[0],
        inputs=[state.body_q, state.body_qd, bodies_per_world, drone_body, target_body, cam_mount_b, env_mask],
        outputs=[
            out["pos_w"],
            out["lin_vel_b"],
            out["ang_vel_b"],
            out["gravity_b"],
            out["target_pos_b"],
            out["cam_xform_w"],
        ],
        device=state.body_q.device,
    )
