"""Parameter bundles shared by the task kernels.

`RuntimeParams` lives in a one-element device array, so a curriculum or an evaluation condition can
change it between steps without a rebuild and without invalidating a captured CUDA graph.
`TaskConsts` is fixed for the life of an environment and passed by value. Both are filled from the run
config by field name (`newton_servo.sim.task_params`), so a field added here must exist there.
"""

from __future__ import annotations

import warp as wp

MOTION_STATIC = wp.constant(0)
MOTION_LATERAL = wp.constant(1)
MOTION_HELIX = wp.constant(2)
MOTION_JUMP = wp.constant(3)
MOTION_EVASIVE = wp.constant(4)
MOTION_CODES = {"static": 0, "lateral": 1, "helix": 2, "jump": 3, "evasive": 4}


@wp.struct
class RuntimeParams:
    target_max_depth_m: float
    target_max_lateral_m: float
    target_max_vertical_m: float
    action_limit: float
    moment_scale_nm: float
    smoothing_alpha: float
    motion: int
    motion_omega_rad_s: float
    lateral_amplitude_m: float
    helix_depth_amplitude_m: float
    helix_vertical_amplitude_m: float
    action_noise_std: float
    cue_noise_std: float
    cue_dropout_prob: float
    jump_angle_min_rad: float
    jump_angle_max_rad: float
    jump_time_min_s: float
    jump_time_max_s: float
    jump_prob: float
    evasive_speed_mps: float
    evasive_turn_rate_rad_s: float
    evasive_height_min_m: float
    evasive_height_max_m: float
    occlusion_steps: int
    occlusion_time_min_s: float
    occlusion_time_max_s: float
    occlusion_prob: float
    reacquire_window_steps: int


@wp.struct
class TaskConsts:
    policy_dt_s: float
    max_episode_steps: int
    max_thrust_n: float
    """rho * m * g: thrust at a_T = 1 [N]."""
    spawn_height_m: float
    yaw_range_rad: float
    lin_vel_range_mps: float
    target_min_depth_m: float
    tilt_range_rad: float
    ang_vel_range_rad_s: float
    min_height_m: float
    max_height_m: float
    min_up_z: float
    max_ang_vel_rad_s: float
    max_lin_vel_mps: float
    desired_depth_m: float
    depth_range_m: float
    center_scale: float
    depth_scale_m: float
    safe_height_min_m: float
    safe_height_max_m: float
    weight_center: float
    weight_depth: float
    weight_visible: float
    weight_ang_vel: float
    weight_height: float
    success_center_error: float
    success_depth_error_m: float
