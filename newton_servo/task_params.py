"""Kernel parameter bundles from the run config: constant task values and run-time parameters."""

from __future__ import annotations

import math

from newton_servo.config import ConditionsConfig, EnvConfig, TaskParams
from newton_servo.kernels.params import MOTION_CODES, RuntimeParams, TaskConsts
from newton_servo.model import ServoModel


def make_task_consts(cfg: EnvConfig, servo: ServoModel) -> TaskConsts:
    """What stays fixed for an environment's life: timing, thrust, reset, termination, reward."""
    c = TaskConsts()
    c.policy_dt_s = cfg.sim.policy_dt_s
    c.max_episode_steps = cfg.sim.max_episode_steps
    c.max_thrust_n = servo.scene.thrust_to_weight * servo.mass_kg * servo.gravity_mps2
    r, term, rw = cfg.reset, cfg.termination, cfg.reward
    c.spawn_height_m = r.spawn_height_m
    c.yaw_range_rad = r.yaw_range_rad
    c.lin_vel_range_mps = r.lin_vel_range_mps
    c.target_min_depth_m = r.target_min_depth_m
    c.min_height_m = term.min_height_m
    c.max_height_m = term.max_height_m
    c.min_up_z = term.min_up_z
    c.max_ang_vel_rad_s = term.max_ang_vel_rad_s
    c.max_lin_vel_mps = term.max_lin_vel_mps
    c.desired_depth_m = rw.desired_depth_m
    c.depth_range_m = cfg.perception.depth_range_m
    c.center_scale = rw.center_scale
    c.depth_scale_m = rw.depth_scale_m
    c.safe_height_min_m = rw.safe_height_min_m
    c.safe_height_max_m = rw.safe_height_max_m
    c.weight_center = rw.weight_center
    c.weight_depth = rw.weight_depth
    c.weight_visible = rw.weight_visible
    c.weight_ang_vel = rw.weight_ang_vel
    c.weight_height = rw.weight_height
    c.success_center_error = rw.success_center_error
    c.success_depth_error_m = rw.success_depth_error_m
    return c


def make_runtime_params(t: TaskParams, c: ConditionsConfig) -> RuntimeParams:
    """What a curriculum or an evaluation condition may change between steps."""
    p = RuntimeParams()
    p.target_max_depth_m = t.target_max_depth_m
    p.target_max_lateral_m = t.target_max_lateral_m
    p.target_max_vertical_m = t.target_max_vertical_m
    p.action_limit = t.action_limit
    p.moment_scale_nm = t.moment_scale_nm
    p.smoothing_alpha = t.smoothing_alpha
    p.motion = MOTION_CODES[c.motion]
    p.motion_omega_rad_s = 2.0 * math.pi * c.motion_freq_hz
    p.lateral_amplitude_m = c.lateral_amplitude_m
    p.helix_depth_amplitude_m = c.helix_depth_amplitude_m
    p.helix_vertical_amplitude_m = c.helix_vertical_amplitude_m
    p.action_noise_std = c.action_noise_std
    p.cue_noise_std = c.cue_noise_std
    p.cue_dropout_prob = c.cue_dropout_prob
    return p
