"""Flight realism inside a differentiable rollout (issue 29): the rotors with their motor lag, drag and wind, the cue's
latency and the camera's rate, sensor noise, and each episode's randomised vehicle, so that APG and SHAC can train
for the crazyflie preset.

Each piece is a step the `wp.Tape` runs backward or a draw fixed for the window (`newton_servo.kernels.diff_sensing`):
- the rotors: the mixer once per policy step and the first-order lag per substep (`newton_servo.kernels.actuators`),
  their thrusts in an array per substep;
- drag on the tape; the wind of each step drawn before the window (its OU gusts advanced off the tape);
- the sensed cue read, per environment, from the window's cue rows at the camera's last frame before the latency;
- the action latency: the action that acts at step t is the raw action of step t - k (of the window before for the
  first k steps, carried over), 0 for the first k steps of an episode, as the environment's action ring;
- the proprioception latency: the sensed body state of step t is the true one of step t - k (from the window before,
  carried over), the episode's first before its start, plus step t's noise;
- the noise of the window's steps drawn before it and added on the tape;
- a new vehicle (mass, inertia, thrust, moments, motor time constants) drawn at each reset by the environment's
  own kernel (`newton_servo.sim.realism.Realism`), fixed for the episode.

Not modelled (the trainer refuses them): randomised camera pitch, focal length, target size or hue.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from newton_servo.config import EnvConfig
from newton_servo.config.realism import AirConfig, RandomizationConfig, SensorConfig, TimingConfig, VehicleConfig
from newton_servo.kernels.actuators import (
    launch_advance_wind,
    launch_apply_vehicle_wrench,
    launch_mix_rotors,
    launch_reset_rotors,
)
from newton_servo.kernels.diff_sensing import (
    launch_copy_proprio_row,
    launch_delay_action,
    launch_draw_sensor_noise,
    launch_sense_cue,
    launch_sense_delayed_proprio,
    launch_sense_proprio,
)
from newton_servo.kernels.dynamics import launch_apply_body_wrench
from newton_servo.kernels.sensing import make_sensing_consts
from newton_servo.sim.realism import Realism

SENSED = ("lin_vel_b", "ang_vel_b", "gravity_b")


def realism_on(cfg: EnvConfig) -> bool:
    """Whether `cfg` asks for anything beyond SPEC 3's ideal vehicle."""
    return (cfg.vehicle, cfg.timing, cfg.sensors, cfg.air, cfg.randomization) != (
        VehicleConfig(), TimingConfig(), SensorConfig(), AirConfig(), RandomizationConfig())


def unsupported_realism(cfg: EnvConfig) -> list[str]:
    """The realism fields of `cfg` the differentiable model does not carry (empty: it carries all that is on)."""
    r = cfg.randomization
    out = [f"randomization.{f}" for f, off in (("camera_pitch_deg", (0.0, 0.0)), ("focal_scale", (1.0, 1.0)),
                                                  ("target_radius_scale", (1.0, 1.0)), ("target_hue_deg", (0.0, 0.0)))
            if tuple(getattr(r, f)) != off]
    return out


class DiffRealism:
    """The realism buffers of a differentiable rollout of `num_envs` environments and `horizon` policy steps of
    `decimation` substeps each (module doc)."""

    def __init__(self, cfg: EnvConfig, servo, num_envs: int, horizon: int, consts, rng_states):
        missing = unsupported_realism(cfg)
        if missing:
            raise ValueError(f"the differentiable model does not carry {', '.join(missing)}")
        self.cfg, self.consts, self.servo = cfg, consts, servo
        n, T, dev = num_envs, horizon, cfg.device
        self.dt = cfg.sim.physics_dt_s
        self.env_realism = Realism(cfg, servo, n, dev, consts, rng_states)
        self.rotors, self.acts = self.env_realism.rotors, self.env_realism.acts
        t = cfg.timing
        self.latency, self.period = t.cue_latency_steps, t.camera_period_steps
        self.history = self.latency + self.period - 1
        """H: the cue rows of the window before that a sensed cue may read."""
        if T < self.history:
            raise ValueError(f"a window of {T} steps is shorter than the cue's latency and camera period need "
                             f"({self.history})")
        self.times_cue = self.history > 0
        self.action_latency, self.proprio_latency = t.action_latency_steps, t.proprio_latency_steps
        if T < max(self.action_latency, self.proprio_latency):
            raise ValueError(f"a window of {T} steps is shorter than the action or proprioception latency "
                             f"({self.action_latency}, {self.proprio_latency})")
        s = cfg.sensors
        self.noisy = s != SensorConfig()
        self.renormalize = s.gravity_noise_std > 0.0
        self.sensing = make_sensing_consts(t, s)

        def z(*shape, dtype=wp.float32, grad=True):
            return wp.zeros(shape if len(shape) > 1 else shape[0], dtype=dtype, device=dev, requires_grad=grad)

        steps = T * cfg.sim.decimation
        self.rotor_cmd = [z(n, 4) for _ in range(T if self.rotors else 1)]
        self.rotor = [z(n, 4) for _ in range(steps + 1 if self.rotors else 1)]
        """The rotors' thrusts at each substep [N] (one array where there are no rotors)."""
        still = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.wind = [z(n, dtype=wp.vec3, grad=False) for _ in range(T)] if cfg.air.moving else [still] * T
        self.noise = tuple(z(T, n, dtype=wp.vec3, grad=False) for _ in range(3))
        """The window's (velocity, gyro, gravity) noise, (T, N) each."""
        self.gyro_bias_b = z(n, dtype=wp.vec3, grad=False)
        kp = self.proprio_latency
        self.sensed = [{k: z(n, dtype=wp.vec3) for k in SENSED} for _ in range(T)] if self.noisy or kp else None
        self.proprio_rows = {k: z(kp + T, n, dtype=wp.vec3) for k in SENSED} if kp else None
        """The true body state of window step s at row k + s (rows 0..k-1: the window before's last k)."""
        self.sensed_cue = [z(n, dtype=wp.vec4) for _ in range(T)] if self.times_cue else None
        k = self.action_latency
        self.carried_actions = [z(n, 4, grad=False) for _ in range(k)]
        """The raw actions of the window before's last k steps (the first k steps act with them)."""
        self.delayed_actions = [z(n, 4) for _ in range(T)] if k else []
        self.raw_actions: list = [None] * T
        self.episode_step = wp.zeros(n, dtype=wp.int32, device=dev)
        self.episode_start = wp.zeros(n, dtype=wp.int32, device=dev)
        self.no_reset = wp.zeros(n, dtype=wp.int32, device=dev)

    # ------------------------------------------------------------------------------------------------
    def reseed(self, rng_states) -> None:
        """The randomised vehicles' stream from the environments' reset RNG states (as the environment's)."""
        self.env_realism.reseed(rng_states)

    def on_reset(self, reset_mask, rng_state) -> None:
        """After the reset kernel (`reset_mask` flags the re-drawn environments): their new vehicles, and their rotors
        at the reset action's thrust."""
        self.env_realism.on_reset(reset_mask, rng_state, advance_wind=False)
        if self.rotors:
            launch_reset_rotors(reset_mask, self.consts, self.env_realism.vehicle, self.rotor[0])

    def prepare(self, episode_length: np.ndarray, reset_mask, rng_state) -> None:
        """Before a window, off the tape: the episode step each environment starts it at, the wind of each of its
        steps (a new episode's drawn where `reset_mask` flags it), and its sensor noise."""
        self.episode_step.assign(episode_length.astype(np.int32))
        self.episode_start.assign((episode_length == 0).astype(np.int32))
        r = self.env_realism
        if self.cfg.air.moving:
            for t, wind in enumerate(self.wind):
                launch_advance_wind(reset_mask if t == 0 else self.no_reset, r.air_consts, rng_state, r.wind_const_w,
                                    r.gust_w, wind)
        if self.noisy:
            launch_draw_sensor_noise(self.episode_start, self.sensing, rng_state, self.gyro_bias_b, *self.noise)

    def carry(self, horizon: int, cue_rows) -> None:
        """At a window's end: the rotors' thrusts and the last H cue rows become the next window's start."""
        if self.rotors:
            wp.copy(self.rotor[0], self.rotor[horizon * self.cfg.sim.decimation])
        if self.history:
            wp.copy(cue_rows[: self.history], cue_rows[horizon: horizon + self.history])
        k = self.action_latency
        for j in range(k):
            wp.copy(self.carried_actions[j], self.raw_actions[horizon - k + j])
        if self.proprio_rows is not None:
            for rows in self.proprio_rows.values():
                wp.copy(rows[: self.proprio_latency], rows[horizon: horizon + self.proprio_latency])

    # ------------------------------------------------------------------------------------------------
    def delay_action(self, t: int, actions):
        """The action that acts at step `t`, from the raw `actions` of each step (`actions` itself without latency)."""
        k = self.action_latency
        if not k:
            return actions
        self.raw_actions[t] = actions
        source = self.raw_actions[t - k] if t >= k else self.carried_actions[t]
        launch_delay_action(source, self.episode_step, t, k, self.delayed_actions[t])
        return self.delayed_actions[t]

    def begin_step(self, t: int, wrench_b) -> None:
        """Policy step `t`, after the action processing: the rotors' thrust commands."""
        if self.rotors:
            launch_mix_rotors(wrench_b, self.env_realism.vehicle, self.rotor_cmd[t])

    def apply_wrench(self, t: int, i: int, state, wrench_b) -> None:
        """Substep `i` (of policy step `t`): the drone's wrench into `state.body_f` (rotors, drag, wind; SPEC 3's
        wrench where none of them is on)."""
        sv = self.servo
        if not self.acts:
            launch_apply_body_wrench(state, wrench_b, sv.bodies_per_world, sv.drone_body)
            return
        k = i if self.rotors else 0
        launch_apply_vehicle_wrench(state, wrench_b, self.rotor_cmd[t if self.rotors else 0], self.env_realism.vehicle,
                                    self.wind[t], self.rotors, self.dt, sv.bodies_per_world, sv.drone_body,
                                    self.rotor[k], self.rotor[k + 1 if self.rotors else 0])

    def sense(self, t: int, body: dict, cue_rows) -> tuple[dict, object]:
        """The body state and cue the policy observes at step `t` (the true ones where sensing is off)."""
        if self.proprio_rows is not None:
            kp = self.proprio_latency
            launch_copy_proprio_row(body, kp + t, self.proprio_rows)
            launch_sense_delayed_proprio(self.proprio_rows, self.noise, t, kp, self.episode_step, self.renormalize,
                                         self.sensed[t])
            body = {**body, **self.sensed[t]}
        elif self.noisy:
            launch_sense_proprio(body, self.noise, t, self.renormalize, self.sensed[t])
            body = {**body, **self.sensed[t]}
        cue = cue_rows[self.history + t]
        if self.times_cue:
            launch_sense_cue(cue_rows, t, self.history, self.episode_step, self.latency, self.period,
                             self.sensed_cue[t])
            cue = self.sensed_cue[t]
        return body, cue
