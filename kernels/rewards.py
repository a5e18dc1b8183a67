"""Rewards, terminations and episode records (SPEC 1, 4): one function per reward term, composed by one kernel.

    r_t = l_c r_center + l_d r_depth + l_v r_visible - l_w r_ang - l_h r_height,  each term x policy dt

A diverged state (non-finite, or beyond the divergence bounds) scores zero and ends the episode as `diverged`;
a crash (height or flip bounds) ends it as died; reaching the time limit alive is a time-out.
"""

from __future__ import annotations

import warp as wp

from newton_servo.kernels.body_state import is_finite_transform
from newton_servo.kernels.params import RuntimeParams, TaskConsts
from newton_servo.kernels.records import EP, EPISODE_FIELDS, REWARD_TERMS

NUM_TERMS = len(REWARD_TERMS)
vec_terms = wp.types.vector(length=NUM_TERMS, dtype=wp.float32)
"""One value per reward term, in REWARD_TERMS order."""


@wp.func
def is_diverged(q: wp.transform, qd: wp.spatial_vector, consts: TaskConsts) -> bool:
    """A non-finite state, or a finite one beyond the divergence bounds (explicit integration at huge rates)."""
    finite = is_finite_transform(q)
    for k in range(6):
        if not wp.isfinite(qd[k]):
            finite = False
    if finite:
        if wp.length(wp.spatial_bottom(qd)) > consts.max_ang_vel_rad_s:
            finite = False
        if wp.length(wp.spatial_top(qd)) > consts.max_lin_vel_mps:
            finite = False
    return not finite


@wp.func
def reward_center(c: wp.vec4, visible: float, consts: TaskConsts) -> float:
    """l_c visible exp(-(u^2 + v^2) / s_c^2) dt."""
    r = visible * wp.exp(-(c[0] * c[0] + c[1] * c[1]) / (consts.center_scale * consts.center_scale))
    return consts.weight_center * r * consts.policy_dt_s


@wp.func
def reward_depth(depth_err_m: float, visible: float, consts: TaskConsts) -> float:
    """l_d visible exp(-|depth - d*| / s_d) dt."""
    r = visible * wp.exp(-depth_err_m / consts.depth_scale_m)
    return consts.weight_depth * r * consts.policy_dt_s


@wp.func
def reward_visible(visible: float, consts: TaskConsts) -> float:
    """l_v visible dt."""
    return consts.weight_visible * visible * consts.policy_dt_s


@wp.func
def reward_ang_vel(ang_vel_b: wp.vec3, consts: TaskConsts) -> float:
    """-l_w |omega_b|^2 dt."""
    r = wp.dot(ang_vel_b, ang_vel_b)
    return -consts.weight_ang_vel * r * consts.policy_dt_s


@wp.func
def reward_height(h: float, consts: TaskConsts) -> float:
    """-l_h (squared distance outside the safe band [h_min, h_max]) dt."""
    r = float(0.0)
    if h < consts.safe_height_min_m:
        r = (consts.safe_height_min_m - h) * (consts.safe_height_min_m - h)
    elif h > consts.safe_height_max_m:
        r = (h - consts.safe_height_max_m) * (h - consts.safe_height_max_m)
    return -consts.weight_height * r * consts.policy_dt_s


@wp.func
def has_crashed(h: float, gravity_b: wp.vec3, consts: TaskConsts) -> bool:
    """Below or above the height bounds, or flipped (the body z-axis' world z below the bound)."""
    up_z = -gravity_b[2]
    return h < consts.min_height_m or h > consts.max_height_m or up_z < consts.min_up_z


@wp.func
def is_success(visible: float, center_err: float, depth_err_m: float, consts: TaskConsts) -> float:
    """1 for a visible, centred step at the desired depth (SPEC 4's thresholds), else 0."""
    if visible > 0.0 and center_err < consts.success_center_error and depth_err_m < consts.success_depth_error_m:
        return 1.0
    return 0.0


@wp.func
def add_step_to_record(ep_acc: wp.array2d[wp.float32], env: int, terms: vec_terms, r: float, length: int,
                       visible: float, center_err: float, depth_err_m: float, success: float, locked: float):
    """Add one step to the running episode record of `env`."""
    for k in range(NUM_TERMS):
        ep_acc[env, k] += terms[k]
    ep_acc[env, EP.REWARD] += r
    ep_acc[env, EP.LENGTH] = float(length)
    ep_acc[env, EP.VISIBLE_STEPS] += visible
    if visible > 0.0:
        ep_acc[env, EP.CENTER_ERROR_SUM] += center_err
        ep_acc[env, EP.DEPTH_ERROR_SUM] += depth_err_m
    ep_acc[env, EP.SUCCESS_STEPS] += success
    ep_acc[env, EP.LOCKED_STEPS] += visible * locked


@wp.func
def track_loss(ep_acc: wp.array2d[wp.float32], env: int, visible: float, locked: float, window_steps: int):
    """Target loss and re-acquisition (issue 27) in the record's `lost_for` state: 0 before the target was first
    seen on lock, 1 while tracking, k >= 2 lost for k - 1 steps, -1 lost past the window. A loss (tracking, then
    not visible) ends re-acquired when the cue is visible and on the true target again within `window_steps`."""
    s = ep_acc[env, EP.LOST_FOR]
    back = visible * locked > 0.5
    if s == 0.0 or s == -1.0:
        if back:
            s = 1.0
    elif s == 1.0:
        if visible < 0.5:
            s = 2.0
    else:
        if back:
            ep_acc[env, EP.LOSSES] += 1.0
            ep_acc[env, EP.REACQUIRED] += 1.0
            ep_acc[env, EP.REACQUIRE_STEPS] += s - 1.0
            s = 1.0
        elif s - 1.0 >= float(window_steps):
            ep_acc[env, EP.LOSSES] += 1.0
            s = -1.0
        else:
            s = s + 1.0
    ep_acc[env, EP.LOST_FOR] = s


@wp.func
def close_record(ep_acc: wp.array2d[wp.float32], episodes_done: wp.array[wp.int32], env: int, timed_out: bool,
                 diverged: bool, ep_last: wp.array2d[wp.float32], ep_first: wp.array2d[wp.float32],
                 step_log: wp.array[wp.float32]):
    """End the episode of `env`: mark how it ended, keep its record (the last one, and the first since the last
    reset), and add it to this step's log sums (then the count). A loss still open at a crash was not re-acquired;
    one open at the time limit is left uncounted (censored)."""
    if timed_out:
        ep_acc[env, EP.TIME_OUT] = 1.0
    elif ep_acc[env, EP.LOST_FOR] >= 2.0:
        ep_acc[env, EP.LOSSES] += 1.0
    if diverged:
        ep_acc[env, EP.DIVERGED] = 1.0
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
def compute_rewards(
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
    bodies_per_world: int,
    drone_body: int,
    pos_w: wp.array[wp.vec3],
    ang_vel_b: wp.array[wp.vec3],
    gravity_b: wp.array[wp.vec3],
    cue: wp.array[wp.vec4],
    on_target: wp.array[wp.float32],
    params: wp.array[RuntimeParams],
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
    """Reward terms x weight x dt, died vs time-out, per-episode sums; finished episodes go to the logs."""
    env = wp.tid()
    b = env * bodies_per_world + drone_body
    diverged = is_diverged(body_q[b], body_qd[b], consts)
    length = episode_length[env] + 1
    c = cue[env]
    visible = float(0.0)
    if c[3] > 0.5:
        visible = 1.0
    depth_m = c[2] * consts.depth_range_m
    center_err = wp.sqrt(c[0] * c[0] + c[1] * c[1])
    depth_err = wp.abs(depth_m - consts.desired_depth_m)
    h = pos_w[env][2]
    t = vec_terms(reward_center(c, visible, consts), reward_depth(depth_err, visible, consts),
                reward_visible(visible, consts), reward_ang_vel(ang_vel_b[env], consts), reward_height(h, consts))
    died = False
    success = 0.0
    if diverged:
        t = vec_terms(0.0)
        visible = 0.0
        died = True
    else:
        died = has_crashed(h, gravity_b[env], consts)
        success = is_success(visible, center_err, depth_err, consts)
    for k in range(NUM_TERMS):
        terms[env, k] = t[k]
    r = float(0.0)
    for k in range(NUM_TERMS):
        r += t[k]
    reward[env] = r
    timed_out = (not died) and length >= consts.max_episode_steps
    add_step_to_record(ep_acc, env, t, r, length, visible, center_err, depth_err, success, on_target[env])
    track_loss(ep_acc, env, visible, on_target[env], params[0].reacquire_window_steps)
    episode_length[env] = length
    done[env] = 0.0
    time_out[env] = 0.0
    if died or timed_out:
        done[env] = 1.0
        if timed_out:
            time_out[env] = 1.0
        close_record(ep_acc, episodes_done, env, timed_out, diverged, ep_last, ep_first, step_log)


def launch_compute_rewards(state, bodies_per_world: int, drone_body: int, body: dict, cue, on_target, params, consts,
                           episode_length, ep_acc, episodes_done, reward, terms, done, time_out, ep_last, ep_first,
                           step_log) -> None:
    """Launcher of `compute_rewards`; `body` holds the body-state arrays by name (`compute_body_state`'s outputs),
    `on_target` (N,) whether each cue lies on the true target (`mark_cues_on_target`)."""
    wp.launch(
        compute_rewards, dim=reward.shape[0],
        inputs=[state.body_q, state.body_qd, bodies_per_world, drone_body, body["pos_w"], body["ang_vel_b"],
                body["gravity_b"], cue, on_target, params, consts, episode_length, ep_acc, episodes_done],
        outputs=[reward, terms, done, time_out, ep_last, ep_first, step_log], device=reward.device,
    )
