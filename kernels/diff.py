"""Differentiable pieces of a servo rollout, for `wp.Tape` (issue: gradients through the simulation).

The rasterised mask is piecewise constant in the state, so its cue has no useful gradient. Here the
cue is analytic: a sphere of radius r at c (pinhole frame: x right, y down, z forward) projects to
the ellipse whose tangent rays satisfy d^T M d = 0, M = c c^T - (|c|^2 - r^2) I; its centre solves
M[:2, :2] x0 = -M[:2, 2], and u = fx x0 / W, v = fy y0 / H. The mean forward depth of the visible cap
is approximated by z - (2/3) r z / |c| (the orthographic cap mean, tilted along the line of sight).
Visibility becomes a smooth factor: a product of logistic ramps on how far the ellipse centre is
inside each image border.
"""

from __future__ import annotations

import warp as wp

from newton_servo.kernels.params import TaskConsts
from newton_servo.kernels.rewards import has_crashed

CRASH_LENGTH_M = 0.25
"""The distance beyond the bounds that doubles a crashed step's cost (`accumulate_servo_loss`) [m]."""


@wp.func
def sigmoid(x: float) -> float:
    """The logistic function, without overflow on either side (an exp of a large argument would make the tape's
    adjoint inf / inf = NaN once the target is far outside the image)."""
    if x >= 0.0:
        return 1.0 / (1.0 + wp.exp(-x))
    e = wp.exp(x)
    return e / (1.0 + e)


@wp.kernel
def compute_analytic_cue(
    cam_xform_w: wp.array[wp.transform],
    target_pos_w: wp.array[wp.vec3],
    intrinsics: wp.array[wp.vec4],
    radius: float,
    width: int,
    height: int,
    depth_range_m: float,
    edge_softness_px: float,
    # outputs
    cue: wp.array[wp.vec4],
):
    """(u, v, d, soft visibility) of the target sphere, differentiable in the camera and target poses."""
    env = wp.tid()
    X = cam_xform_w[env]
    p = wp.transform_point(wp.transform_inverse(X), target_pos_w[env])  # USD camera frame: x right, y up, -z
    c = wp.vec3(p[0], -p[1], -p[2])  # pinhole frame
    cc = wp.dot(c, c) - radius * radius
    m00 = c[0] * c[0] - cc
    m11 = c[1] * c[1] - cc
    m01 = c[0] * c[1]
    m02 = c[0] * c[2]
    m12 = c[1] * c[2]
    det = m00 * m11 - m01 * m01
    x0 = (-m02 * m11 + m12 * m01) / det
    y0 = (-m12 * m00 + m02 * m01) / det
    k = intrinsics[0]
    px = k[2] + k[0] * x0
    py = k[3] + k[1] * y0
    depth = c[2] - (2.0 / 3.0) * radius * c[2] / wp.length(c)
    s = edge_softness_px
    vis = sigmoid(px / s) * sigmoid((float(width) - px) / s) * sigmoid(py / s) * sigmoid((float(height) - py) / s)
    vis = vis * sigmoid((c[2] - radius) * 20.0)  # in front of the camera
    cue[env] = wp.vec4((px - k[2]) / float(width), (py - k[3]) / float(height), depth / depth_range_m, vis)


@wp.kernel
def compute_servo_action(
    lin_vel_b: wp.array[wp.vec3],
    ang_vel_b: wp.array[wp.vec3],
    gravity_b: wp.array[wp.vec3],
    cue: wp.array[wp.vec4],
    cue_prev: wp.array[wp.vec4],
    has_prev: float,
    gains: wp.array[float],
    signs: wp.vec4,
    sign_d: float,
    use_depth: float,
    a_hover: float,
    desired_depth_norm: float,
    policy_dt_s: float,
    thrust_limit: float,
    moment_limit: float,
    # outputs
    action: wp.array2d[float],
):
    """The classical servo law (SPEC 6) with soft visibility gating; gains in `GAIN_NAMES` order:
    kp_u, kd_u, kd_wz, kp_v, kd_v, kd_vz, kp_r, kd_r, kp_p, kd_p, kp_d, kd_d; signs = (s_u, s_v, s_r, s_p)."""
    env = wp.tid()
    c = cue[env]
    cp = cue_prev[env]
    vis = c[3]
    du = has_prev * (c[0] - cp[0]) / policy_dt_s
    dv = has_prev * (c[1] - cp[1]) / policy_dt_s
    de = has_prev * (c[2] - cp[2]) / policy_dt_s
    e_d = c[2] - desired_depth_norm
    w = ang_vel_b[env]
    g = gravity_b[env]
    vz = lin_vel_b[env][2]
    a_tz = vis * signs[0] * (gains[0] * c[0] + gains[1] * du) - gains[2] * w[2]
    a_t = a_hover + vis * signs[1] * (gains[3] * c[1] + gains[4] * dv) - gains[5] * vz
    a_tx = signs[2] * gains[6] * g[1] - gains[7] * w[0]
    a_ty = signs[3] * gains[8] * g[0] - gains[9] * w[1] + use_depth * vis * sign_d * (gains[10] * e_d + gains[11] * de)
    action[env, 0] = wp.clamp(a_t, -thrust_limit, thrust_limit)
    action[env, 1] = wp.clamp(a_tx, -moment_limit, moment_limit)
    action[env, 2] = wp.clamp(a_ty, -moment_limit, moment_limit)
    action[env, 3] = wp.clamp(a_tz, -moment_limit, moment_limit)


@wp.kernel
def accumulate_servo_loss(
    pos_w: wp.array[wp.vec3],
    lin_vel_b: wp.array[wp.vec3],
    ang_vel_b: wp.array[wp.vec3],
    gravity_b: wp.array[wp.vec3],
    cue: wp.array[wp.vec4],
    consts: TaskConsts,
    scale: float,
    crash_weight: float,
    depth_pull: float,
    height_pull: float,
    center_pull: float,
    alive_in: wp.array[float],
    # outputs
    alive_out: wp.array[float],
    reward: wp.array[float],
    loss: wp.array[float],
    terms: wp.array2d[float],
):
    """loss += -scale * r_t with the servo reward's terms (SPEC 4), smoothed where they have kinks; `alive_out` is
    `alive_in` with 0 where this step crashed (the environment's height and flip bounds) or left its rate and speed
    bounds, so that the window's end knows the episodes that ended in it; `reward` is the step's r_t.

    The environment ends a crashed episode, and its lost future reward is what teaches PPO to stay in the bounds; a
    return cut at the crash has no gradient of that loss. So with `crash_weight` > 0, from the crash to the window's
    end the drone, still simulated, earns none of the positive terms and pays crash_weight times the most they give
    per step, times 1 + its distance beyond the bounds / `CRASH_LENGTH_M` (height, and the up axis' world z), into
    the height term's column: a cost of crashing whose gradient leads back into the bounds and, through the
    dynamics, away from the actions that left them. With 0 the reward is SPEC 4's, crash or not.

    `depth_pull` > 0 adds to the loss alone (not to `reward` or `terms`) depth_pull * visibility * |depth - d*| per
    second: a pull towards the set distance whose gradient does not fade with the error, as SPEC 4's exp(-|e|) term's
    does (at 3 m its slope is a twentieth of that at 0). `height_pull` > 0 adds, to the loss alone, height_pull times
    the height term's squared distance outside the safe band per second: a steeper wall before the termination
    bounds than SPEC 4's weight gives, where a drone that crosses them flies on in the window. `center_pull` > 0 adds,
    to the loss alone, center_pull * visibility * |(u, v)| per second: a pull to the image centre with a slope that
    does not vanish near it, as SPEC 4's Gaussian centre term's does."""
    env = wp.tid()
    h = pos_w[env][2]
    speed = wp.length(lin_vel_b[env])
    rate = wp.length(ang_vel_b[env])
    gone = has_crashed(h, gravity_b[env], consts) or rate > consts.max_ang_vel_rad_s or \
        speed > consts.max_lin_vel_mps or not wp.isfinite(h + speed + rate + gravity_b[env][2])
    alive = wp.where(gone, 0.0, alive_in[env])
    alive_out[env] = alive
    c = cue[env]
    vis = c[3]
    depth_err = c[2] * consts.depth_range_m - consts.desired_depth_m
    r_center = vis * wp.exp(-(c[0] * c[0] + c[1] * c[1]) / (consts.center_scale * consts.center_scale))
    r_depth = vis * wp.exp(-wp.sqrt(depth_err * depth_err + 1.0e-4) / consts.depth_scale_m)
    w = ang_vel_b[env]
    r_ang = wp.dot(w, w)
    lo = wp.max(consts.safe_height_min_m - h, 0.0)
    hi = wp.max(h - consts.safe_height_max_m, 0.0)
    r_height = lo * lo + hi * hi
    dt = consts.policy_dt_s
    t0 = consts.weight_center * r_center * dt
    t1 = consts.weight_depth * r_depth * dt
    t2 = consts.weight_visible * vis * dt
    t3 = -consts.weight_ang_vel * r_ang * dt
    t4 = -consts.weight_height * r_height * dt
    if crash_weight > 0.0:  # a crashed drone forfeits the reward and pays for how far out it is
        crashed = 1.0 - alive
        t0 = t0 * alive
        t1 = t1 * alive
        t2 = t2 * alive
        up_z = -gravity_b[env][2]
        excess = wp.max(h - consts.max_height_m, 0.0) + wp.max(consts.min_height_m - h, 0.0) + \
            wp.max(consts.min_up_z - up_z, 0.0)
        best = consts.weight_center + consts.weight_depth + consts.weight_visible
        t4 = t4 - crash_weight * crashed * best * consts.policy_dt_s * (1.0 + excess / CRASH_LENGTH_M)
    if not wp.isfinite(t0 + t1 + t2 + t3 + t4):  # a diverged drone: no reward, and no gradient through it
        t0 = 0.0
        t1 = 0.0
        t2 = 0.0
        t3 = 0.0
        t4 = 0.0
    wp.atomic_add(terms, env, 0, t0)
    wp.atomic_add(terms, env, 1, t1)
    wp.atomic_add(terms, env, 2, t2)
    wp.atomic_add(terms, env, 3, t3)
    wp.atomic_add(terms, env, 4, t4)
    r = t0 + t1 + t2 + t3 + t4
    reward[env] = r
    pull = 0.0
    if depth_pull > 0.0 and wp.isfinite(depth_err * vis):
        pull = depth_pull * vis * wp.sqrt(depth_err * depth_err + 1.0e-4) * dt
    if height_pull > 0.0 and wp.isfinite(r_height):
        pull = pull + height_pull * r_height * dt
    if center_pull > 0.0 and wp.isfinite((c[0] + c[1]) * vis):
        pull = pull + center_pull * vis * wp.sqrt(c[0] * c[0] + c[1] * c[1] + 1.0e-6) * dt
    wp.atomic_add(loss, 0, -scale * (r - pull))


def launch_compute_analytic_cue(cam_xform_w, target_pos_w, intrinsics, radius: float, width: int, height: int,
                                depth_range_m: float, edge_softness_px: float, cue) -> None:
    """Launcher of `compute_analytic_cue`."""
    wp.launch(compute_analytic_cue, dim=cue.shape[0],
              inputs=[cam_xform_w, target_pos_w, intrinsics, radius, width, height, depth_range_m, edge_softness_px],
              outputs=[cue], device=cue.device)


def launch_compute_servo_action(body: dict, cue, cue_prev, has_prev: float, gains, signs, sign_d: float,
                                use_depth: float, a_hover: float, desired_depth_norm: float, policy_dt_s: float,
                                thrust_limit: float, moment_limit: float, action) -> None:
    """Launcher of `compute_servo_action`; `body` holds the body-state arrays by name."""
    wp.launch(compute_servo_action, dim=action.shape[0],
              inputs=[body["lin_vel_b"], body["ang_vel_b"], body["gravity_b"], cue, cue_prev, has_prev, gains, signs,
                      sign_d, use_depth, a_hover, desired_depth_norm, policy_dt_s, thrust_limit, moment_limit],
              outputs=[action], device=action.device)


def launch_accumulate_servo_loss(body: dict, cue, consts, scale: float, crash_weight: float, depth_pull: float,
                                 height_pull: float, center_pull: float, alive_in, alive_out, reward, loss,
                                 terms) -> None:
    """Launcher of `accumulate_servo_loss`; `body` holds the body-state arrays by name."""
    wp.launch(accumulate_servo_loss, dim=cue.shape[0],
              inputs=[body["pos_w"], body["lin_vel_b"], body["ang_vel_b"], body["gravity_b"], cue, consts, scale,
                      float(crash_weight), float(depth_pull), float(height_pull), float(center_pull), alive_in],
              outputs=[alive_out, reward, loss, terms], device=cue.device)


@wp.kernel
def hold_crashed_drones(
    stepped_q: wp.array[wp.transform],
    stepped_qd: wp.array[wp.spatial_vector],
    prev_q: wp.array[wp.transform],
    alive: wp.array[float],
    bodies_per_world: int,
    drone_body: int,
    # outputs
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
):
    """The substep's state: the solver's (`stepped_*`), except that a drone whose episode ended (`alive` 0) stays
    where the substep found it (`prev_q`), at rest. The environment ends a crashed episode; a window that flew the
    drone on would integrate its rates explicitly without bound (the gyroscopic term grows with the rate squared), so
    its terms, and the tape's adjoints through it, could overflow. Held, its later terms are those of the crash
    state, whose gradient still leads back to the actions before the crash."""
    b = wp.tid()
    env = b // bodies_per_world
    if b - env * bodies_per_world == drone_body and alive[env] <= 0.0:
        body_q[b] = prev_q[b]
        body_qd[b] = wp.spatial_vector()
    else:
        body_q[b] = stepped_q[b]
        body_qd[b] = stepped_qd[b]


def launch_hold_crashed_drones(stepped, prev, alive, bodies_per_world: int, drone_body: int, state_out) -> None:
    """Launcher of `hold_crashed_drones` (Newton states: the solver's output `stepped`, its input `prev`, and
    `state_out`, the substep's state)."""
    wp.launch(hold_crashed_drones, dim=stepped.body_q.shape[0],
              inputs=[stepped.body_q, stepped.body_qd, prev.body_q, alive, int(bodies_per_world), int(drone_body)],
              outputs=[state_out.body_q, state_out.body_qd], device=stepped.body_q.device)
