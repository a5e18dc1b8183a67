"""The realism stages of the step (issue 26), on the environment's buffers: action latency in front of SPEC 3's
action processing, the rotors (mixer and motor lag), drag and wind in each physics substep, and sensing (latency,
camera rate, noise) between the true body state and cue and the observation.

Each stage exists only where its config asks for it, so the ideal vehicle runs exactly today's kernels (and replays
the reference trace bit for bit). Everything is preallocated here and launched on the device: no host sync.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import warp as wp

from newton_servo.config import EnvConfig
from newton_servo.config.realism import RAY_FOCAL_LEVELS, SensorConfig, TimingConfig
from newton_servo.kernels.actuators import (
    AirConsts,
    VehicleParams,
    launch_advance_wind,
    launch_apply_vehicle_wrench,
    launch_mix_rotors,
    launch_reset_rotors,
    vehicle_params_array,
)
from newton_servo.kernels.sensing import (
    allocate_sensing,
    launch_advance_sensors,
    launch_clear_action_history,
    launch_delay_actions,
    launch_refill_sensors,
    make_sensing_consts,
)
from newton_servo.kernels.randomize import (
    NO_DRAW,
    launch_pitch_cameras,
    launch_randomize_vehicles,
    make_randomization_consts,
)
from newton_servo.sim.task_params import fill_struct

DR_STREAM = 0x5EED_D0A1
"""Mixed into the reset RNG states to give the randomisation a stream of its own."""


class Realism:
    """The realism buffers of `num_envs` environments and the launches that use them."""

    def __init__(self, cfg: EnvConfig, servo, num_envs: int, device, consts, rng_states, perception=None):
        self.cfg = cfg
        self.consts = consts
        self.rotors = cfg.vehicle.actuator == "rotors"
        self.air = cfg.air.active
        self.randomizes = cfg.randomization.active
        self.acts = self.rotors or self.air or self.randomizes
        """Whether the substeps apply the vehicle's wrench through `apply_vehicle_wrench` (else SPEC 3's); randomising
        the vehicle needs it (the thrust and moment scales)."""
        self.delays_actions = cfg.timing.action_latency_steps > 0
        self.senses = dataclasses.replace(cfg.timing, action_latency_steps=0) != TimingConfig() or \
            cfg.sensors != SensorConfig()
        """Whether the observation reads sensed copies of the body state and cue (else the true ones)."""
        n = num_envs
        self.sensing = allocate_sensing(n, cfg.timing, device) if (self.senses or self.delays_actions) else None
        self.sensing_consts = make_sensing_consts(cfg.timing, cfg.sensors)
        self.rotor_thrust = None
        """(N, 4) the rotors' thrusts [N] (rotor numbering: `newton_servo.kernels.actuators`), None for the ideal
        actuator."""
        self.wind_w = None
        """(N,) vec3 the wind of this step [m/s], world frame; None in still air."""
        if self.acts:
            self.vehicle = vehicle_params_array(
                n, device, rotor_max_thrust_n=consts.max_thrust_n / 4.0, **vars(servo.scene.rotors),
                drag_linear_n_s_m=cfg.air.drag_linear_n_s_m, drag_quadratic_n_s2_m2=cfg.air.drag_quadratic_n_s2_m2,
                thrust_scale=1.0, moment_scale=1.0)
            z = lambda *shape, dtype=wp.float32: wp.zeros(shape, dtype=dtype, device=device)
            self.rotor_cmd, self._rotor_thrust = z(n, 4), z(n, 4)
            self.wind_const_w, self.gust_w, self._wind_w = z(n, dtype=wp.vec3), z(n, dtype=wp.vec3), z(n, dtype=wp.vec3)
            self.air_consts = fill_struct(AirConsts, cfg.sim, cfg.air)
            self.nominal = self.vehicle.numpy()[0].copy()  # (a view of the device array on the CPU)
            if self.rotors:
                self.rotor_thrust = self._rotor_thrust
            if cfg.air.moving:
                self.wind_w = self._wind_w
        if self.randomizes:
            self.model, self.servo = servo.model, servo
            self.ranges = make_randomization_consts(cfg.randomization)
            self.nominal_vehicle = VehicleParams()
            for name in VehicleParams.vars:
                setattr(self.nominal_vehicle, name, float(self.nominal[name]))
            self.nominal_inertia = wp.mat33(*np.asarray(servo.inertia_kg_m2, dtype=np.float32).reshape(9))
            self.dr_rng = wp.zeros(n, dtype=wp.uint32, device=device)
            self.scales = wp.array(np.tile(np.array(NO_DRAW, dtype=np.float32), (n, 1)), dtype=wp.float32,
                                   device=device)
            """(N, len(DRAWS)) this episode's draws (`newton_servo.kernels.randomize.DRAWS`): the factors of mass,
            inertia, thrust, moment, motor time constant; the camera pitch offset [rad]; the factors of focal length
            and target size; the target hue offset [deg]."""
            self.pitches = tuple(cfg.randomization.camera_pitch_deg) != (0.0, 0.0)
            r = cfg.randomization
            self.views = perception if r.views else None
            """The perception whose views the draws set (focal length, target size and hue), where those are on."""
            ray_levels = cfg.perception.mode == "raytraced" and tuple(r.focal_scale) != (1.0, 1.0)
            self.focal_levels = RAY_FOCAL_LEVELS if ray_levels else 0
            if self.views is not None:
                self.views.randomize_from(self.scales, r.focal_scale, self.focal_levels)
            q = servo.scene.camera.mount_quat_b  # xyzw
            self.mount_q = wp.quat(*q)
            self.reseed(rng_states)

    def reseed(self, rng_states) -> None:
        """Restart the randomisation's RNG stream from the environments' reset RNG states (its own stream: the
        states with their bits mixed), so that a seed, or given states, replay the same vehicles."""
        if self.randomizes:
            self.dr_rng.assign((np.asarray(rng_states, dtype=np.uint32) ^ np.uint32(DR_STREAM)).astype(np.uint32))

    # ------------------------------------------------------------------------------------------------
    def actions_in(self, actions):
        """The actions that act this step: those given `timing.action_latency_steps` steps before."""
        if not self.delays_actions:
            return actions
        s = self.sensing
        launch_delay_actions(actions, self.cfg.timing.action_latency_steps, s.action_ring, s.delayed_actions)
        return s.delayed_actions

    def begin_step(self, wrench_b) -> None:
        """Once per policy step, after the action processing: the rotors' thrust commands."""
        if self.rotors:
            launch_mix_rotors(wrench_b, self.vehicle, self.rotor_cmd)

    def apply_wrench(self, state, wrench_b, bodies_per_world: int, drone_body: int) -> None:
        """One physics substep's wrench on each drone (rotors with their lag, drag, wind), into `state.body_f`."""
        launch_apply_vehicle_wrench(state, wrench_b, self.rotor_cmd, self.vehicle, self._wind_w, int(self.rotors),
                                    self.cfg.sim.physics_dt_s, bodies_per_world, drone_body, self._rotor_thrust)

    def on_reset(self, reset_mask, rng_state, advance_wind: bool = True) -> None:
        """Right after the reset kernel, once per step (`reset_mask` flags the environments it re-drew): their
        rotors at the reset action's thrust and an empty action history; the wind of every environment (a new one
        where reset, the gusts advanced one policy step elsewhere), unless `advance_wind` is off (a differentiable
        rollout draws a window's wind itself)."""
        if self.randomizes:  # first: the rotors start at the new vehicle's reset thrust
            sv = self.servo
            launch_randomize_vehicles(reset_mask, self.ranges, self.nominal_vehicle, sv.mass_kg, self.nominal_inertia,
                                      sv.bodies_per_world, sv.drone_body, self.focal_levels, self.dr_rng, self.vehicle,
                                      self.model, self.scales)
            if self.views is not None:
                self.views.randomize_views(reset_mask)
        if self.rotors:
            launch_reset_rotors(reset_mask, self.consts, self.vehicle, self._rotor_thrust)
        if self.acts and self.cfg.air.moving and advance_wind:
            launch_advance_wind(reset_mask, self.air_consts, rng_state, self.wind_const_w, self.gust_w, self._wind_w)
        if self.delays_actions:
            launch_clear_action_history(reset_mask, self.sensing.action_ring)

    def sense(self, body: dict, cue, episode_length, rng_state, reset_mask=None) -> None:
        """Sensing of the current true body state and cue: advance every environment one step (`reset_mask` None,
        after the physics), or refill the flagged ones (after a reset; an empty array: every one)."""
        if not self.senses:
            return
        if reset_mask is None:
            launch_advance_sensors(body, cue, episode_length, self.sensing_consts, rng_state, self.sensing)
        else:
            launch_refill_sensors(reset_mask, body, cue, self.sensing_consts, rng_state, self.sensing)

    def turn_cameras(self, env_mask, cam_xform_w) -> None:
        """After a body-state update of the environments in `env_mask` (empty: every one): their randomised camera
        pitch."""
        if self.randomizes and self.pitches:
            launch_pitch_cameras(env_mask, self.mount_q, self.scales, cam_xform_w)

    def observed(self, body: dict, cue) -> tuple[dict, object]:
        """The body state and cue the observation reads: the sensed copies where sensing is on."""
        if not self.senses:
            return body, cue
        return {**body, **self.sensing.sensed}, self.sensing.sensed_cue
