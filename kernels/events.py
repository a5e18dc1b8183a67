"""Movers and target-loss events (issue 27): the target and the moving distractors on their paths, jumps out of the
field of view, evasive motion, and the occluder that crosses the line of sight.

A world's movers are k = 0 (the target, moving as the run-time `RuntimeParams` say) and k >= 1 (the scene's moving
distractors, `Mover` rows from the scene file). Every mover is a kinematic Newton body, so both perception paths draw
it. A mover on a periodic path (static, lateral, helix) is placed from the time alone, at its offset from the
target's reset position; a jumping or evasive one moves from its state (`pos`, `vel`), which a reset restarts.
Random draws (jump times and angles, occlusion windows) happen at a reset and only for what is on, so the random
streams of a run without these events are those of before.
"""

from __future__ import annotations

import warp as wp

from newton_servo.kernels.params import MOTION_EVASIVE, MOTION_JUMP, RuntimeParams, TaskConsts
from newton_servo.kernels.task import path_offset, path_velocity

PARK_DEPTH_M = wp.constant(100.0)
"""An idle occluder waits this far below its world's target (under the ground, out of every view)."""


@wp.struct
class Mover:
    """A body that follows a motion mode: its index within a world, its mode and path, its offset from the
    target's reset position [m]."""

    body: int
    motion: int
    omega_rad_s: float
    lateral_m: float
    depth_m: float
    vertical_m: float
    offset_m: wp.vec3


@wp.func
def mover_of(k: int, p: RuntimeParams, target_body: int, movers: wp.array[Mover]) -> Mover:
    """Mover k of a world: the target (k = 0, from the run-time parameters) or moving distractor k - 1."""
    if k > 0:
        return movers[k - 1]
    m = Mover()
    m.body = target_body
    m.motion = p.motion
    m.omega_rad_s = p.motion_omega_rad_s
    m.lateral_m = p.lateral_amplitude_m
    m.depth_m = p.helix_depth_amplitude_m
    m.vertical_m = p.helix_vertical_amplitude_m
    m.offset_m = wp.vec3(0.0, 0.0, 0.0)
    return m


@wp.func
def place_on_path(m: Mover, start: wp.vec3, t: float, b: int, body_q: wp.array[wp.transform],
                  body_qd: wp.array[wp.spatial_vector]):
    """Body `b` where mover `m`'s periodic path from `start` is at time t [s], with the path's velocity."""
    off = path_offset(m.motion, m.omega_rad_s, m.lateral_m, m.depth_m, m.vertical_m, t)
    body_q[b] = wp.transform(start + off, wp.quat_identity())
    body_qd[b] = wp.spatial_vector(path_velocity(m.motion, m.omega_rad_s, m.lateral_m, m.depth_m, m.vertical_m, t),
                                   wp.vec3(0.0, 0.0, 0.0))


@wp.func
def camera_position_w(drone: wp.transform, cam_mount_b: wp.transform) -> wp.vec3:
    return wp.transform_get_translation(wp.transform_multiply(drone, cam_mount_b))


@wp.func
def jump_position(drone: wp.transform, pos: wp.vec3, angle_rad: float) -> wp.vec3:
    """Where a jump puts a body at `pos`: `angle_rad` off the drone's heading about the vertical, at the same
    horizontal distance and height offset from the drone."""
    p = wp.transform_get_translation(drone)
    fwd = wp.quat_rotate(wp.transform_get_rotation(drone), wp.vec3(1.0, 0.0, 0.0))
    heading = wp.atan2(fwd[1], fwd[0])
    rel = pos - p
    r = wp.sqrt(rel[0] * rel[0] + rel[1] * rel[1])
    a = heading + angle_rad
    return p + wp.vec3(r * wp.cos(a), r * wp.sin(a), rel[2])


@wp.func
def evasive_velocity(cam: wp.transform, pos: wp.vec3, vel: wp.vec3, p: RuntimeParams, dt: float) -> wp.vec3:
    """The next velocity of an evasive body: towards the direction away from the camera's axis (perpendicular to
    it), turned by at most evasive_turn_rate_rad_s * dt, at evasive_speed_mps, its vertical part cut at the height
    bounds."""
    q = wp.transform_get_rotation(cam)
    axis = wp.quat_rotate(q, wp.vec3(0.0, 0.0, -1.0))
    e = pos - wp.transform_get_translation(cam)
    away = e - wp.dot(e, axis) * axis
    if wp.length(away) < 1.0e-4:
        away = wp.quat_rotate(q, wp.vec3(1.0, 0.0, 0.0))
    want = wp.normalize(away)
    speed = wp.length(vel)
    d = want
    if speed > 1.0e-6:
        cur = vel / speed
        c = wp.clamp(wp.dot(cur, want), -1.0, 1.0)
        step = p.evasive_turn_rate_rad_s * dt
        if wp.acos(c) > step:
            side = want - c * cur
            if wp.length(side) < 1.0e-6:
                side = wp.quat_rotate(q, wp.vec3(0.0, 1.0, 0.0))
            side = wp.normalize(side - wp.dot(side, cur) * cur)
            d = cur * wp.cos(step) + side * wp.sin(step)
    v = p.evasive_speed_mps * d
    if (pos[2] <= p.evasive_height_min_m and v[2] < 0.0) or (pos[2] >= p.evasive_height_max_m and v[2] > 0.0):
        v = wp.vec3(v[0], v[1], 0.0)
    return v


@wp.kernel
def move_bodies(
    target_anchor_w: wp.array[wp.vec3],
    episode_length: wp.array[wp.int32],
    params: wp.array[RuntimeParams],
    consts: TaskConsts,
    movers: wp.array[Mover],
    bodies_per_world: int,
    drone_body: int,
    target_body: int,
    cam_mount_b: wp.transform,
    jump_step: wp.array2d[wp.int32],
    jump_angle: wp.array2d[wp.float32],
    # in/out
    pos: wp.array2d[wp.vec3],
    vel: wp.array2d[wp.vec3],
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
):
    """Place mover k of each world where it is when the step being taken ends (one thread per world and mover)."""
    env, k = wp.tid()
    p = params[0]
    m = mover_of(k, p, target_body, movers)
    steps = episode_length[env] + 1
    t = float(steps) * consts.policy_dt_s
    b = env * bodies_per_world + m.body
    drone = body_q[env * bodies_per_world + drone_body]
    if m.motion == MOTION_JUMP:
        x = pos[env, k]
        if steps == jump_step[env, k]:
            x = jump_position(drone, x, jump_angle[env, k])
            pos[env, k] = x
        body_q[b] = wp.transform(x, wp.quat_identity())
        body_qd[b] = wp.spatial_vector(wp.vec3(0.0), wp.vec3(0.0))
    elif m.motion == MOTION_EVASIVE:
        v = evasive_velocity(wp.transform_multiply(drone, cam_mount_b), pos[env, k], vel[env, k], p,
                             consts.policy_dt_s)
        x = pos[env, k] + v * consts.policy_dt_s
        pos[env, k] = x
        vel[env, k] = v
        body_q[b] = wp.transform(x, wp.quat_identity())
        body_qd[b] = wp.spatial_vector(v, wp.vec3(0.0))
    else:
        place_on_path(m, target_anchor_w[env] + m.offset_m, t, b, body_q, body_qd)


@wp.kernel
def restart_events(
    reset_mask: wp.array[wp.int32],
    draw: int,
    target_anchor_w: wp.array[wp.vec3],
    params: wp.array[RuntimeParams],
    consts: TaskConsts,
    movers: wp.array[Mover],
    bodies_per_world: int,
    target_body: int,
    occluder_body: int,
    # in/out
    rng_state: wp.array[wp.uint32],
    jump_step: wp.array2d[wp.int32],
    jump_angle: wp.array2d[wp.float32],
    pos: wp.array2d[wp.vec3],
    vel: wp.array2d[wp.vec3],
    occlusion: wp.array[wp.vec2i],
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
):
    """Start the movers and events of each world flagged in `reset_mask` (empty: every one) again at its target's
    reset position; with `draw`, draw its jumps and occlusion window (a world keeps them otherwise)."""
    env = wp.tid()
    if reset_mask.shape[0] > 0:
        if reset_mask[env] == 0:
            return
    p = params[0]
    rng = rng_state[env]
    for k in range(pos.shape[1]):
        m = mover_of(k, p, target_body, movers)
        x = target_anchor_w[env] + m.offset_m
        pos[env, k] = x
        vel[env, k] = wp.vec3(0.0, 0.0, 0.0)
        if k > 0:  # the target's start is reset_envs'
            place_on_path(m, x, 0.0, env * bodies_per_world + m.body, body_q, body_qd)
        if draw != 0:
            jump_step[env, k] = -1
            if m.motion == MOTION_JUMP:
                if wp.randf(rng) < p.jump_prob:
                    t = wp.randf(rng, p.jump_time_min_s, p.jump_time_max_s)
                    jump_step[env, k] = wp.max(1, int(wp.round(t / consts.policy_dt_s)))
                    a = wp.randf(rng, p.jump_angle_min_rad, p.jump_angle_max_rad)
                    if wp.randf(rng) < 0.5:
                        a = -a
                    jump_angle[env, k] = a
    if draw != 0:
        occlusion[env] = wp.vec2i(-1, -1)
        if p.occlusion_steps > 0 and occluder_body >= 0:
            if wp.randf(rng) < p.occlusion_prob:
                start = wp.max(1, int(wp.round(wp.randf(rng, p.occlusion_time_min_s, p.occlusion_time_max_s)
                                               / consts.policy_dt_s)))
                occlusion[env] = wp.vec2i(start, start + p.occlusion_steps)
    rng_state[env] = rng
    if occluder_body >= 0:
        b = env * bodies_per_world + occluder_body
        body_q[b] = wp.transform(target_anchor_w[env] - wp.vec3(0.0, 0.0, PARK_DEPTH_M), wp.quat_identity())
        body_qd[b] = wp.spatial_vector(wp.vec3(0.0), wp.vec3(0.0))


@wp.kernel
def place_occluders(
    episode_length: wp.array[wp.int32],
    occlusion: wp.array[wp.vec2i],
    target_anchor_w: wp.array[wp.vec3],
    bodies_per_world: int,
    drone_body: int,
    target_body: int,
    occluder_body: int,
    cam_mount_b: wp.transform,
    # outputs
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
):
    """Each world's occluder where it is when the step being taken ends: on the line of sight, halfway between
    camera and target, during the world's occlusion window [start, end) of policy steps; parked otherwise."""
    env = wp.tid()
    steps = episode_length[env] + 1
    w = occlusion[env]
    b = env * bodies_per_world + occluder_body
    x = target_anchor_w[env] - wp.vec3(0.0, 0.0, PARK_DEPTH_M)
    if steps >= w[0] and steps < w[1]:
        cam = camera_position_w(body_q[env * bodies_per_world + drone_body], cam_mount_b)
        x = cam + 0.5 * (wp.transform_get_translation(body_q[env * bodies_per_world + target_body]) - cam)
    body_q[b] = wp.transform(x, wp.quat_identity())
    body_qd[b] = wp.spatial_vector(wp.vec3(0.0), wp.vec3(0.0))


def launch_move_bodies(target_anchor_w, episode_length, params, consts, movers, bodies_per_world: int, drone_body: int,
                       target_body: int, cam_mount_b, events, state) -> None:
    """Launcher of `move_bodies` into `state`; `events` holds the movers' state arrays by name (`jump_step`,
    `jump_angle`, `pos`, `vel`: (N, K))."""
    wp.launch(move_bodies, dim=events["pos"].shape,
              inputs=[target_anchor_w, episode_length, params, consts, movers, bodies_per_world, drone_body,
                      target_body, cam_mount_b, events["jump_step"], events["jump_angle"]],
              outputs=[events["pos"], events["vel"], state.body_q, state.body_qd], device=target_anchor_w.device)


def launch_restart_events(reset_mask, draw: bool, target_anchor_w, params, consts, movers, bodies_per_world: int,
                          target_body: int, occluder_body: int, rng_state, events, state) -> None:
    """Launcher of `restart_events` on `state`; `events` as for `launch_move_bodies`, plus `occlusion` (N,)."""
    wp.launch(restart_events, dim=target_anchor_w.shape[0],
              inputs=[reset_mask, int(draw), target_anchor_w, params, consts, movers, bodies_per_world, target_body,
                      occluder_body],
              outputs=[rng_state, events["jump_step"], events["jump_angle"], events["pos"], events["vel"],
                       events["occlusion"], state.body_q, state.body_qd], device=target_anchor_w.device)


def launch_place_occluders(episode_length, occlusion, target_anchor_w, bodies_per_world: int, drone_body: int,
                           target_body: int, occluder_body: int, cam_mount_b, state) -> None:
    """Launcher of `place_occluders` into `state`."""
    wp.launch(place_occluders, dim=target_anchor_w.shape[0],
              inputs=[episode_length, occlusion, target_anchor_w, bodies_per_world, drone_body, target_body,
                      occluder_body, cam_mount_b],
              outputs=[state.body_q, state.body_qd], device=target_anchor_w.device)
