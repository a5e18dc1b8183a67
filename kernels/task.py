"""Task kernels: target paths, resets and observations (SPEC 1, 3, 7); rewards are in `rewards.py`, the movers
(target, moving distractors) and the occluder in `events.py`."""

from __future__ import annotations

import warp as wp

from newton_servo.kernels.params import MOTION_HELIX, MOTION_LATERAL, RuntimeParams, TaskConsts
from newton_servo.kernels.records import EPISODE_FIELDS, MEMORY_HORIZON_S, OBS_EXT_DIM, OBS_FULL_DIM

PRIVILEGED_DIM = 5
"""Critic extras: target position in the body frame (3, known even when the target is out of view), the
noise-free normalised cue depth (0 when not visible) and visibility."""


@wp.func
def path_offset(motion: int, omega: float, lateral_m: float, depth_m: float, vertical_m: float, t: float) -> wp.vec3:
    """Offset of a body on a periodic path from its reset position at time t [s] (SPEC 7.3); zero for the other
    modes (static; jump and evasive move from a state, `newton_servo.kernels.events`)."""
    wt = omega * t
    if motion == MOTION_LATERAL:
        return wp.vec3(0.0, lateral_m * wp.sin(wt), 0.0)
    if motion == MOTION_HELIX:
        return wp.vec3(depth_m * (1.0 - wp.cos(wt)), lateral_m * wp.sin(wt), vertical_m * wp.sin(0.5 * wt))
    return wp.vec3(0.0, 0.0, 0.0)


@wp.func
def path_velocity(motion: int, omega: float, lateral_m: float, depth_m: float, vertical_m: float, t: float) -> wp.vec3:
    """The time derivative of `path_offset`."""
    wt = omega * t
    if motion == MOTION_LATERAL:
        return wp.vec3(0.0, lateral_m * omega * wp.cos(wt), 0.0)
    if motion == MOTION_HELIX:
        return wp.vec3(depth_m * omega * wp.sin(wt), lateral_m * omega * wp.cos(wt),
                       vertical_m * 0.5 * omega * wp.cos(0.5 * wt))
    return wp.vec3(0.0, 0.0, 0.0)


@wp.func
def target_offset_w(p: RuntimeParams, t: float) -> wp.vec3:
    """Offset of a moving target from its reset position at time t [s] (SPEC 7.3)."""
    return path_offset(p.motion, p.motion_omega_rad_s, p.lateral_amplitude_m, p.helix_depth_amplitude_m,
                       p.helix_vertical_amplitude_m, t)


@wp.func
def target_velocity_w(p: RuntimeParams, t: float) -> wp.vec3:
    return path_velocity(p.motion, p.motion_omega_rad_s, p.lateral_amplitude_m, p.helix_depth_amplitude_m,
                         p.helix_vertical_amplitude_m, t)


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
    anchor = pos + wp.quat_rotate(q, wp.vec3(depth, lateral, vertical))  # ahead of the heading, whatever the tilt
    if consts.tilt_range_rad > 0.0:  # drawn last: a level reset keeps its random stream
        tr = consts.tilt_range_rad
        roll = wp.randf(rng, -tr, tr)
        pitch = wp.randf(rng, -tr, tr)
        q = q * wp.quat_from_axis_angle(wp.vec3(0.0, 1.0, 0.0), pitch) * wp.quat_from_axis_angle(wp.vec3(1.0, 0.0, 0.0), roll)
        body_q[b] = wp.transform(pos, q)
    if consts.ang_vel_range_rad_s > 0.0:
        wr = consts.ang_vel_range_rad_s
        rates_b = wp.vec3(wp.randf(rng, -wr, wr), wp.randf(rng, -wr, wr), wp.randf(rng, -wr, wr))
        body_qd[b] = wp.spatial_vector(vel, wp.quat_rotate(q, rates_b))  # body_qd's angular part is world frame
    rng_state[env] = rng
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
    episode_length: wp.array[wp.int32],
    commit: int,
    # in/out
    rng_state: wp.array[wp.uint32],
    last_cue: wp.array[wp.vec3],
    since_seen_s: wp.array[wp.float32],
    # outputs
    obs_full: wp.array2d[wp.float32],
    obs_policy: wp.array2d[wp.float32],
    obs_critic: wp.array2d[wp.float32],
):
    """12D observation [v_b, omega_b, g_b, u, v, d] with the evaluation-time cue noise and dropout, then the memory
    of the observed cue [seen, last u, v, d, time since seen] (a new episode's starts empty); `commit` 1 keeps the
    memory as this step's (0 for a look at the state before a reset)."""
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
    last = last_cue[env]
    since = since_seen_s[env] + consts.policy_dt_s
    if episode_length[env] == 0:
        last = wp.vec3(0.0)
        since = MEMORY_HORIZON_S
    seen = float(0.0)
    if u != 0.0 or v != 0.0 or d != 0.0:  # a removed or invisible cue is all zeros
        seen = 1.0
        last = wp.vec3(finite_or_zero(u), finite_or_zero(v), finite_or_zero(d))
        since = 0.0
    since = wp.min(since, MEMORY_HORIZON_S)
    if commit != 0:
        last_cue[env] = last
        since_seen_s[env] = since
    full = wp.vector(lv[0], lv[1], lv[2], av[0], av[1], av[2], g[0], g[1], g[2], u, v, d, seen, last[0], last[1],
                     last[2], since, length=OBS_EXT_DIM, dtype=float)
    for k in range(OBS_EXT_DIM):
        x = finite_or_zero(full[k])
        full[k] = x
        if k < OBS_FULL_DIM:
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


def launch_reset_envs(done, params, consts, bodies_per_world: int, drone_body: int, target_body: int, rng_state, state,
                      smoothed, ep_acc, episode_length, target_anchor_w, reset_mask) -> None:
    """Launcher of `reset_envs` on `state` (the environments flagged in `done`)."""
    wp.launch(reset_envs, dim=done.shape[0],
              inputs=[done, params, consts, bodies_per_world, drone_body, target_body],
              outputs=[rng_state, state.body_q, state.body_qd, smoothed, ep_acc, episode_length, target_anchor_w,
                       reset_mask], device=done.device)


def launch_compute_observations(body: dict, cue, params, consts, policy_columns, episode_length, commit: bool,
                                rng_state, memory: tuple, obs_full, obs_policy, obs_critic) -> None:
    """Launcher of `compute_observations`; `body` holds the body-state arrays by name, `memory` the (N,) vec3 last
    cue and (N,) float32 time since seen."""
    wp.launch(compute_observations, dim=obs_full.shape[0],
              inputs=[body["lin_vel_b"], body["ang_vel_b"], body["gravity_b"], body["target_pos_b"], cue, params, consts,
                      policy_columns, episode_length, int(commit)],
              outputs=[rng_state, *memory, obs_full, obs_policy, obs_critic], device=obs_full.device)
