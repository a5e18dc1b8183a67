"""Sensing inside a differentiable rollout (issue 29): the crazyflie preset's cue latency, camera rate and sensor
noise as steps the `wp.Tape` can run backward.

The environment's sensing (`newton_servo.kernels.sensing`) shifts rings in place, which a tape cannot replay. Here
every policy step keeps its own arrays instead:
- the cues of a window are the rows of one (H + T + 1, N) array, step s at row H + s, with H = k_c + P - 1 rows of the
  window before (copied over, off the tape): the sensed cue of step t is the row of the camera's last frame at or
  before t - k_c, chosen per environment from its episode's step at the window's start (`sense_cue`);
- the noise of a window is drawn before it, off the tape (`draw_sensor_noise`), and added on it (`sense_proprio`):
  a draw is a fixed input of the window, as a noise sample is of a real flight.

The rules are the environment's (`newton_servo.kernels.sensing`, per episode step k = episode_length):

    held_k = cue_k if k % P == 0 else held_{k-1};  sensed cue_k = held_{k - k_c} (held_0 before the episode's start)
    b_k = b_{k-1} + sigma_b xi (b_0 = 0);  sensed = (v + sigma_v xi, omega + b + sigma_g xi, normalize(g + sigma_a xi))

Proprioception latency and action latency are not modelled here (the crazyflie preset has neither; the trainer
refuses them).
"""

from __future__ import annotations

import warp as wp

from newton_servo.kernels.sensing import SensingConsts, randn_vec3


@wp.kernel
def draw_sensor_noise(
    episode_start: wp.array[wp.int32],
    consts: SensingConsts,
    # in/out
    rng_state: wp.array[wp.uint32],
    gyro_bias_b: wp.array[wp.vec3],
    # outputs
    velocity_noise: wp.array2d[wp.vec3],
    gyro_noise: wp.array2d[wp.vec3],
    gravity_noise: wp.array2d[wp.vec3],
):
    """The noise of each of a window's T steps (rows), per environment: white noise on the velocity, the gyro's
    white noise plus its walking bias, and the gravity direction's. The bias restarts at 0 where the window's first
    step is its episode's first (`episode_start` 1) and walks once per step after; a std of 0 draws nothing."""
    env = wp.tid()
    bias = gyro_bias_b[env]
    fresh = episode_start[env] != 0
    if fresh:
        bias = wp.vec3(0.0, 0.0, 0.0)
    zero = wp.vec3(0.0, 0.0, 0.0)
    for t in range(velocity_noise.shape[0]):
        if consts.gyro_bias_walk_std > 0.0 and (t > 0 or not fresh):
            bias = bias + consts.gyro_bias_walk_std * randn_vec3(rng_state, env)
        v = zero
        if consts.velocity_noise_std > 0.0:
            v = consts.velocity_noise_std * randn_vec3(rng_state, env)
        w = bias
        if consts.gyro_noise_std > 0.0:
            w = w + consts.gyro_noise_std * randn_vec3(rng_state, env)
        g = zero
        if consts.gravity_noise_std > 0.0:
            g = consts.gravity_noise_std * randn_vec3(rng_state, env)
        velocity_noise[t, env] = v
        gyro_noise[t, env] = w
        gravity_noise[t, env] = g
    gyro_bias_b[env] = bias


@wp.func
def noisy_gravity(g: wp.vec3, noise: wp.vec3, renormalize: int) -> wp.vec3:
    """The sensed gravity direction: the true one plus noise, renormalised where it has noise."""
    x = g + noise
    if renormalize != 0:
        x = wp.normalize(x)
    return x


@wp.kernel
def sense_proprio(
    lin_vel_b: wp.array[wp.vec3],
    ang_vel_b: wp.array[wp.vec3],
    gravity_b: wp.array[wp.vec3],
    velocity_noise: wp.array2d[wp.vec3],
    gyro_noise: wp.array2d[wp.vec3],
    gravity_noise: wp.array2d[wp.vec3],
    step: int,
    renormalize: int,
    # outputs
    sensed_lin_vel_b: wp.array[wp.vec3],
    sensed_ang_vel_b: wp.array[wp.vec3],
    sensed_gravity_b: wp.array[wp.vec3],
):
    """Step `step`'s sensed body velocity, rates and gravity direction: the true ones plus the window's noise (the
    gravity direction renormalised where it has noise)."""
    env = wp.tid()
    sensed_lin_vel_b[env] = lin_vel_b[env] + velocity_noise[step, env]
    sensed_ang_vel_b[env] = ang_vel_b[env] + gyro_noise[step, env]
    sensed_gravity_b[env] = noisy_gravity(gravity_b[env], gravity_noise[step, env], renormalize)


@wp.kernel
def sense_cue(
    cues: wp.array2d[wp.vec4],
    step: int,
    history: int,
    episode_step: wp.array[wp.int32],
    latency: int,
    period: int,
    # outputs
    sensed_cue: wp.array[wp.vec4],
):
    """Step `step`'s sensed cue: the cue of the camera's last frame at or before `step - latency` (a frame every
    `period` steps of the episode; `episode_step` is each environment's at the window's start), the episode's first
    before its start. `cues` holds step s at row `history + s`."""
    env = wp.tid()
    e0 = episode_step[env]
    s = step - latency
    k = e0 + s
    if k < 0:
        s = -e0
    else:
        s = s - k % period
    sensed_cue[env] = cues[history + s, env]


def launch_draw_sensor_noise(episode_start, consts, rng_state, gyro_bias_b, velocity_noise, gyro_noise,
                             gravity_noise) -> None:
    """Launcher of `draw_sensor_noise`; off the tape (a window's fixed draws)."""
    wp.launch(draw_sensor_noise, dim=episode_start.shape[0], inputs=[episode_start, consts],
              outputs=[rng_state, gyro_bias_b, velocity_noise, gyro_noise, gravity_noise],
              device=episode_start.device, record_tape=False)


def launch_sense_proprio(body: dict, noise: tuple, step: int, renormalize: bool, sensed: dict) -> None:
    """Launcher of `sense_proprio`; `body` and `sensed` hold the body-state arrays by name, `noise` the (velocity,
    gyro, gravity) noise of the window."""
    wp.launch(sense_proprio, dim=body["lin_vel_b"].shape[0],
              inputs=[body["lin_vel_b"], body["ang_vel_b"], body["gravity_b"], *noise, int(step), int(renormalize)],
              outputs=[sensed["lin_vel_b"], sensed["ang_vel_b"], sensed["gravity_b"]], device=body["lin_vel_b"].device)


@wp.kernel
def sense_delayed_proprio(
    rows_lin_vel_b: wp.array2d[wp.vec3],
    rows_ang_vel_b: wp.array2d[wp.vec3],
    rows_gravity_b: wp.array2d[wp.vec3],
    velocity_noise: wp.array2d[wp.vec3],
    gyro_noise: wp.array2d[wp.vec3],
    gravity_noise: wp.array2d[wp.vec3],
    step: int,
    latency: int,
    episode_step: wp.array[wp.int32],
    renormalize: int,
    # outputs
    sensed_lin_vel_b: wp.array[wp.vec3],
    sensed_ang_vel_b: wp.array[wp.vec3],
    sensed_gravity_b: wp.array[wp.vec3],
):
    """Step `step`'s sensed body velocity, rates and gravity direction under a proprioception latency k: the true ones
    of step `step - k`, or of the episode's first step where that is before it (`episode_step` is each
    environment's at the window's start), plus this step's noise. The rows hold window step s at row k + s (rows 0..k-1:
    the window before's last k)."""
    env = wp.tid()
    s = wp.max(step - latency, -episode_step[env])
    r = latency + s
    sensed_lin_vel_b[env] = rows_lin_vel_b[r, env] + velocity_noise[step, env]
    sensed_ang_vel_b[env] = rows_ang_vel_b[r, env] + gyro_noise[step, env]
    sensed_gravity_b[env] = noisy_gravity(rows_gravity_b[r, env], gravity_noise[step, env], renormalize)


@wp.kernel
def copy_proprio_row(
    lin_vel_b: wp.array[wp.vec3],
    ang_vel_b: wp.array[wp.vec3],
    gravity_b: wp.array[wp.vec3],
    row: int,
    # outputs
    rows_lin_vel_b: wp.array2d[wp.vec3],
    rows_ang_vel_b: wp.array2d[wp.vec3],
    rows_gravity_b: wp.array2d[wp.vec3],
):
    """The body state of one step into row `row` of the proprioception rows (on the tape)."""
    env = wp.tid()
    rows_lin_vel_b[row, env] = lin_vel_b[env]
    rows_ang_vel_b[row, env] = ang_vel_b[env]
    rows_gravity_b[row, env] = gravity_b[env]


def launch_sense_delayed_proprio(rows: dict, noise: tuple, step: int, latency: int, episode_step, renormalize: bool,
                                 sensed: dict) -> None:
    """Launcher of `sense_delayed_proprio`; `rows` and `sensed` hold the arrays by name (`lin_vel_b`, `ang_vel_b`,
    `gravity_b`), `noise` the (velocity, gyro, gravity) noise of the window."""
    out = [sensed["lin_vel_b"], sensed["ang_vel_b"], sensed["gravity_b"]]
    rows_ = [rows["lin_vel_b"], rows["ang_vel_b"], rows["gravity_b"]]
    wp.launch(sense_delayed_proprio, dim=out[0].shape[0],
              inputs=[*rows_, *noise, int(step), int(latency), episode_step, int(renormalize)], outputs=out,
              device=out[0].device)


def launch_copy_proprio_row(body: dict, row: int, rows: dict) -> None:
    """Launcher of `copy_proprio_row`."""
    wp.launch(copy_proprio_row, dim=body["lin_vel_b"].shape[0],
              inputs=[body["lin_vel_b"], body["ang_vel_b"], body["gravity_b"], int(row)],
              outputs=[rows["lin_vel_b"], rows["ang_vel_b"], rows["gravity_b"]], device=body["lin_vel_b"].device)


@wp.kernel
def delay_action(
    source: wp.array2d[wp.float32],
    episode_step: wp.array[wp.int32],
    step: int,
    latency: int,
    # outputs
    delayed: wp.array2d[wp.float32],
):
    """Step `step`'s acting action: `source`, the raw action of step `step - latency`, where the episode is that old
    by then (`episode_step` is each environment's at the window's start), else the reset action 0 (the environment's
    action ring starts full of zeros)."""
    env, k = wp.tid()
    a = float(0.0)
    if episode_step[env] + step >= latency:
        a = source[env, k]
    delayed[env, k] = a


def launch_delay_action(source, episode_step, step: int, latency: int, delayed) -> None:
    """Launcher of `delay_action` (on the tape: the acting action's adjoint reaches the raw one)."""
    wp.launch(delay_action, dim=delayed.shape, inputs=[source, episode_step, int(step), int(latency)],
              outputs=[delayed], device=delayed.device)


def launch_sense_cue(cues, step: int, history: int, episode_step, latency: int, period: int, sensed_cue) -> None:
    """Launcher of `sense_cue`."""
    wp.launch(sense_cue, dim=sensed_cue.shape[0],
              inputs=[cues, int(step), int(history), episode_step, int(latency), int(period)],
              outputs=[sensed_cue], device=sensed_cue.device)
