"""The movers and target-loss events of a `ServoEnv` (issue 27): their state buffers and the launches of
`newton_servo.kernels.events` in the step's order.

`move` runs after the physics (target, moving distractors, then the occluder, so the line of sight is this step's);
`restart` after a reset draws each reset world's jumps and occlusion window and puts its movers at the start.
"""

from __future__ import annotations

import warp as wp

from newton_servo.kernels.events import (
    Mover,
    launch_move_bodies,
    launch_place_occluders,
    launch_restart_events,
)
from newton_servo.sim.model import ServoModel


class Events:
    """Buffers of `num_envs` worlds: K = 1 + the scene's moving distractors movers each, one occlusion window."""

    def __init__(self, servo: ServoModel, num_envs: int, device: str, cam_mount_b):
        self.servo = servo
        self.cam_mount_b = cam_mount_b
        rows = [Mover() for _ in servo.movers]
        for row, info in zip(rows, servo.movers, strict=True):
            row.body, row.motion, row.omega_rad_s = info.body, info.motion_code, info.omega_rad_s
            row.lateral_m, row.depth_m, row.vertical_m = info.amplitudes_m
            row.offset_m = wp.vec3(*info.offset_m)
        self.movers = wp.array(rows, dtype=Mover, device=device) if rows else wp.zeros(0, dtype=Mover, device=device)
        shape = (num_envs, 1 + len(rows))
        self.state = {
            "jump_step": wp.full(shape, -1, dtype=wp.int32, device=device),  # (N, K) policy step of the jump, -1: none
            "jump_angle": wp.zeros(shape, dtype=wp.float32, device=device),  # (N, K) its angle off the heading [rad]
            "pos": wp.zeros(shape, dtype=wp.vec3, device=device),  # (N, K) a jumping or evasive mover's position [m]
            "vel": wp.zeros(shape, dtype=wp.vec3, device=device),  # (N, K) an evasive mover's velocity [m/s]
            "occlusion": wp.full(num_envs, wp.vec2i(-1, -1), dtype=wp.vec2i, device=device),  # (N,) [start, end)
        }

    @property
    def occlusion_window(self) -> wp.array:
        """(N,) vec2i: each world's occlusion, [start, end) in policy steps of its episode (-1, -1: none)."""
        return self.state["occlusion"]

    @property
    def jump_step(self) -> wp.array:
        """(N, K) int32: the policy step of each mover's jump in its episode (-1: none); column 0 is the target."""
        return self.state["jump_step"]

    def move(self, target_anchor_w, episode_length, params, consts, state) -> None:
        """Every mover and occluder where it is when the step being taken ends."""
        sv = self.servo
        launch_move_bodies(target_anchor_w, episode_length, params, consts, self.movers, sv.bodies_per_world,
                           sv.drone_body, sv.target_body, self.cam_mount_b, self.state, state)
        if sv.occluder_body >= 0:
            launch_place_occluders(episode_length, self.state["occlusion"], target_anchor_w, sv.bodies_per_world,
                                   sv.drone_body, sv.target_body, sv.occluder_body, self.cam_mount_b, state)

    def restart(self, reset_mask, params, consts, target_anchor_w, rng_state, state, draw: bool = True) -> None:
        """The worlds of `reset_mask` (empty: all) start their movers again; with `draw`, new events."""
        sv = self.servo
        launch_restart_events(reset_mask, draw, target_anchor_w, params, consts, self.movers, sv.bodies_per_world,
                              sv.target_body, sv.occluder_body, rng_state, self.state, state)
