"""Task kernels: target motion, rewards and terminations, resets, observations (SPEC 1, 3, 4, 7)."""

from __future__ import annotations

import warp as wp

from newton_servo.kernels.body_state import is_finite_transform
from newton_servo.kernels.params import (
    EP_CENTER_ERR_SUM,
    EP_DEPTH_ERR_SUM,
    EP_LENGTH,
    EP_DIVERGED,
    EP_REWARD,
    EP_SUCCESS_STEPS,
    EP_TIME_OUT,
    EP_VISIBLE_STEPS,
    EPISODE_FIELDS,
    MOTION_HELIX,
    MOTION_LATERAL,
    RuntimeParams,
    TaskConsts,
)


@wp.func
def target_offset_w(p: RuntimeParams, t: float) -> wp.vec3:
    """Offset of a moving target from its reset position at time t [s] (SPEC 7.3)."""
    wt = p.motion_omega_rad_s * t
    if p.motion == MOTION_LATERAL:
        return wp.vec3(0.0, p.lateral_amplitude_m * wp.sin(wt), 0.0)
    if p.motion == MOTION_HELIX:
        return wp.vec3(
            p.helix_depth_amplitude_m * (1.0 - wp.cos(wt)),
            p.lateral_amplitude_m * wp.sin(wt),
            p.helix_vertical_amplitude_m * wp.sin(0.5 * wt),
        )
    return wp.vec3(0.0, 0.0, 0.0)


@wp.func
def target_velocity_w(p: RuntimeParams, t: float) -> wp.vec3:
    w = p.motion_omega_rad_s
    wt = w * t
    if p.motion == MOTION_LATERAL:
        return wp.vec3(0.0, p.lateral_amplitude_m * w * wp.cos(wt), 0.0)
    if p.motion == MOTION_HELIX:
        return wp.vec3(
            p.helix_depth_amplitude_m * w * wp.sin(wt),
            p.lateral_amplitude_m * w * wp.cos(wt),
            p.helix_vertical_amplitude_m * 0.5 * w * wp.cos(0.5 * wt),
        )
    return wp.vec3(0.0, 0.0, 0.0)


@wp.kernel
def move_targets(
    target_anchor_w: wp.array[wp.vec3],
    episode_length: wp.array[wp.int32],
    params: wp.array[RuntimeParams],
    consts: TaskConsts,
    bodies_per_world: int,
    target_body: int,
    # outputs
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
):
    """Place each kinematic target on its path at the time the step being taken ends."""
    env = wp.tid()
    p = params[0]
    t = float(episode_length[env] + 1) * consts.policy_dt_s
    b = env * bodies_per_world + target_body
    body_q[b] = wp.transform(target_anchor_w[env] + target_offset_w(p, t), wp.quat_identity())
    body_qd[b] = wp.spatial_vector(target_velocity_w(p, t), wp.vec3(0.0, 0.0, 0.0))


@wp.kernel
def compute_rewards(
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
    bodies_per_world: int,
    drone_body: int,
    pos_w: wp.array[wp.vec3],
    ang_vel_b: wp.array[wp.vec3],
    gravity_b: wp.array[wp.vec3],
    cue: wp.array[wp.vec4],
    consts: TaskConsts,
    # in/out
    episode_length: wp.array[wp.int32],
    ep_acc: wp.array2d[wp.float32],
    episodes_done: wp.array[wp.int32],
    # outputs
    reward: wp.array[wp.float32],
    terms: wp.array2d[wp.float32],
    done: wp.array[wp.float32],
    time_out: wp.array[wp.float32],
    ep_last: wp.array2d[wp.float32],
    ep_first: wp.array2d[wp.float32],
    step_log: wp.array[wp.float32],
):
    """Reward terms x weight x dt, died vs time-out, per-episode sums; finished episodes go to the logs.

    A diverged state (non-finite, or beyond the divergence bounds) scores zero and ends the episode."""
    env = wp.tid()
    b = env * bodies_per_world + drone_body
    qd = body_qd[b]
    finite = is_finite_transform(body_q[b])
    for k in range(6):
        if not wp.isfinite(qd[k]):
            finite = False
    if finite:  # a finite but blown-up state (explicit integration at huge rates) is a divergence too
        if wp.length(wp.spatial_bottom(qd)) > consts.max_ang_vel_rad_s:
            finite = False
        if wp.length(wp.spatial_top(qd)) > consts.max_lin_vel_mps:
            finite = False
    length = episode_length[env] + 1
    c = cue[env]
    visible = float(0.0)
    if c[3] > 0.5:
        visible = 1.0
    depth_m = c[2] * consts.depth_range_m
    center_err = wp.sqrt(c[0] * c[0] + c[1] * c[1])
    depth_err = wp.abs(depth_m - consts.desired_depth_m)
    h = pos_w[env][2]
    r_center = visible * wp.exp(-(c[0] * c[0] + c[1] * c[1]) / (consts.center_scale * consts.center_scale))
    r_depth = visible * wp.exp(-depth_err / consts.depth_scale_m)
    w = ang_vel_b[env]
    r_ang = wp.dot(w, w)
    r_height = float(0.0)
    if h < consts.safe_height_min_m:
        r_height = (consts.safe_height_min_m - h) * (consts.safe_height_min_m - h)
    elif h > consts.safe_height_max_m:
        r_height = (h - consts.safe_height_max_m) * (h - consts.safe_height_max_m)
    dt = consts.policy_dt_s
    t0 = consts.weight_center * r_center * dt
    t1 = consts.weight_depth * r_depth * dt
    t2 = consts.weight_visible * visible * dt
    t3 = -consts.weight_ang_vel * r_ang * dt
    t4 = -consts.weight_height * r_height * dt
    died = False
    success = 0.0
    if not finite:
        t0 = 0.0
        t1 = 0.0
        t2 = 0.0
        t3 = 0.0
        t4 = 0.0
        visible = 0.0
        died = True
    else:
        up_z = -gravity_b[env][2]
        died = h < consts.min_height_m or h > consts.max_height_m or up_z < consts.min_up_z
        if visible > 0.0 and center_err < consts.success_center_error and depth_err < consts.success_depth_error_m:
            success = 1.0
    terms[env, 0] = t0
    terms[env, 1] = t1
    terms[env, 2] = t2
    terms[env, 3] = t3
    terms[env, 4] = t4
    r = t0 + t1 + t2 + t3 + t4
    reward[env] = r
    timed_out = (not died) and length >= consts.max_episode_steps
    ep_acc[env, 0] += t0
    ep_acc[env, 1] += t1
    ep_acc[env, 2] += t2
    ep_acc[env, 3] += t3
    ep_acc[env, 4] += t4
    ep_acc[env, EP_REWARD] += r
    ep_acc[env, EP_LENGTH] = float(length)
    ep_acc[env, EP_VISIBLE_STEPS] += visible
    if visible > 0.0:
        ep_acc[env, EP_CENTER_ERR_SUM] += center_err
        ep_acc[env, EP_DEPTH_ERR_SUM] += depth_err
    ep_acc[env, EP_SUCCESS_STEPS] += success
    episode_length[env] = length
    done[env] = 0.0
    time_out[env] = 0.0
    if died or timed_out:
        done[env] = 1.0
        if timed_out:
            time_out[env] = 1.0
            ep_acc[env, EP_TIME_OUT] = 1.0
        if not finite:
            ep_acc[env, EP_DIVERGED] = 1.0
        first = episodes_done[env] == 0
        for f in range(EPISODE_FIELDS):
            x = ep_acc[env, f]
            ep_last[env, f] = x
            if first:
                ep_first[env, f] = x
            wp.atomic_add(step_log, f, x)
        wp.atomic_add(step_log, EPISODE_FIELDS, 1.0)
        episodes_done[env] = episodes_done[env] + 1


@wp.kernel
def reset_envs(
    done: wp.array[wp.float32],
    params: wp.array[RuntimeParams],
    consts: TaskConsts,
    bodies_per_world: int,
    drone_body: int,
    target_body: int,
    # in/out
    rng_state: wp.array[wp.uint32],
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
    smoothed: wp.array2d[wp.float32],
    ep_acc: wp.array2d[wp.float32],
    episode_length: wp.array[wp.int32],
    target_anchor_w: wp.array[wp.vec3],
    reset_mask: wp.array[wp.int32],
):
    """Re-draw the drone and target of every done environment (SPEC 1 reset); others are untouched."""
    env = wp.tid()
    if done[env] < 0.5:
        reset_mask[env] = 0
        return
    reset_mask[env] = 1
    p = params[0]
    rng = rng_state[env]
    yaw = wp.randf(rng, -consts.yaw_range_rad, consts.yaw_range_rad)
    vr = consts.lin_vel_range_mps
    vel = wp.vec3(wp.randf(rng, -vr, vr), wp.randf(rng, -vr, vr), wp.randf(rng, -vr, vr))
    q = wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), yaw)
    pos = wp.vec3(0.0, 0.0, consts.spawn_height_m)
    b = env * bodies_per_world + drone_body
    body_q[b] = wp.transform(pos, q)
    body_qd[b] = wp.spatial_vector(vel, wp.vec3(0.0, 0.0, 0.0))
    depth = wp.randf(rng, consts.target_min_depth_m, wp.max(p.target_max_depth_m, consts.target_min_depth_m))
    lateral = wp.randf(rng, -p.target_max_lateral_m, p.target_max_lateral_m)
    vertical = wp.randf(rng, -p.target_max_vertical_m, p.target_max_vertical_m)
    rng_state[env] = rng
    anchor = pos + wp.quat_rotate(q, wp.vec3(depth, lateral, vertical))
    target_anchor_w[env] = anchor
    tb = env * bodies_per_world + target_body
    body_q[tb] = wp.transform(anchor, wp.quat_identity())
    body_qd[tb] = wp.spatial_vector(target_velocity_w(p, 0.0), wp.vec3(0.0, 0.0, 0.0))
    for k in range(4):
        smoothed[env, k] = 0.0
    for f in range(EPISODE_FIELDS):
        ep_acc[env, f] = 0.0
    episode_length[env] = 0


@wp.func
def finite_or_zero(x: float) -> float:
    if wp.isfinite(x):
        return x
    return 0.0


@wp.kernel
def compute_observations(
    lin_vel_b: wp.array[wp.vec3],
    ang_vel_b: wp.array[wp.vec3],
    gravity_b: wp.array[wp.vec3],
    target_pos_b: wp.array[wp.vec3],
    cue: wp.array[wp.vec4],
    params: wp.array[RuntimeParams],
    consts: TaskConsts,
    policy_columns: wp.array[wp.int32],
    # in/out
    rng_state: wp.array[wp.uint32],
    # outputs
    obs_full: wp.array2d[wp.float32],
    obs_policy: wp.array2d[wp.float32],
    obs_critic: wp.array2d[wp.float32],
):
    """12D observation [v_b, omega_b, g_b, u, v, d] with the evaluation-time cue noise and dropout."""
    env = wp.tid()
    p = params[0]
    rng = rng_state[env]
    c = cue[env]
    u = c[0]
    v = c[1]
    d = c[2]
    if c[3] > 0.5:
        if p.cue_noise_std > 0.0:
            u = u + p.cue_noise_std * wp.randn(rng)
            v = v + p.cue_noise_std * wp.randn(rng)
            d = d + p.cue_noise_std * wp.randn(rng)
    if p.cue_dropout_prob > 0.0:
        if wp.randf(rng) < p.cue_dropout_prob:
            u = 0.0
            v = 0.0
            d = 0.0
    rng_state[env] = rng
    lv = lin_vel_b[env]
    av = ang_vel_b[env]
    g = gravity_b[env]
    full = wp.vector(lv[0], lv[1], lv[2], av[0], av[1], av[2], g[0], g[1], g[2], u, v, d, length=12, dtype=float)
    for k in range(12):
        x = finite_or_zero(full[k])
        full[k] = x
        obs_full[env, k] = x
    n_policy = policy_columns.shape[0]
    for k in range(n_policy):
        x = full[policy_columns[k]]
        obs_policy[env, k] = x
        obs_critic[env, k] = x
    if obs_critic.shape[1] > n_policy:
        t = target_pos_b[env]
        obs_critic[env, n_policy + 0] = finite_or_zero(t[0])
        obs_critic[env, n_policy + 1] = finite_or_zero(t[1])
        obs_critic[env, n_policy + 2] = finite_or_zero(t[2])
        obs_critic[env, n_policy + 3] = finite_or_zero(c[2])
        obs_critic[env, n_policy + 4] = c[3]
