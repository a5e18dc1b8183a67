"""The vectorised servo environment: an rsl-rl `VecEnv` over Newton and Warp.

`step()` follows the IsaacLab skeleton: actions -> decimation x (wrench, physics substep) -> target
motion -> body state and cue -> rewards, died vs time-out -> reset of done environments -> their cue
-> observations. Everything inside runs as Warp kernels on preallocated buffers, with no host sync,
and on CUDA as one captured graph. Torch tensors are zero-copy views of the Warp buffers.

Besides the VecEnv contract, the public seams for tools, tuners and tests: `reset(seed=..., rng_states=...)`,
`reset_idx(env_ids)`, `place(...)` (set poses), `step_physics(actions)` (the substeps alone, for benchmarks) and
`compute_rewards()` (the reward stage on the current buffers).
"""

from __future__ import annotations

import warnings

import newton
import numpy as np
import torch
import warp as wp
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from newton_servo.config import (
    IMAGE_VARIANTS,
    POLICY_COLUMNS,
    ConditionsConfig,
    ConfigError,
    EnvConfig,
    TaskParams,
    validate_env_config,
)
from newton_servo.kernels.body_state import launch_compute_body_state
from newton_servo.kernels.dynamics import launch_apply_body_wrench, launch_process_actions
from newton_servo.kernels.params import RuntimeParams
from newton_servo.kernels.records import EPISODE_FIELDS, REWARD_TERMS
from newton_servo.kernels.rewards import launch_compute_rewards
from newton_servo.kernels.task import (
    OBS_FULL_DIM,
    PRIVILEGED_DIM,
    launch_compute_observations,
    launch_reset_envs,
)
from newton_servo.sim.episode_log import EpisodeLog
from newton_servo.sim.events import Events
from newton_servo.sim.model import ServoModel, build_servo_model
from newton_servo.sim.perception import make_perception
from newton_servo.sim.realism import Realism
from newton_servo.sim.task_params import make_runtime_params, make_task_consts


def seed_rng_states(seed: int, num_envs: int) -> np.ndarray:
    """A distinct, reproducible 32-bit RNG state per environment."""
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x5E7F0])
    return ss.generate_state(num_envs, dtype=np.uint32)


class ServoEnv(VecEnv):
    """`num_envs` quadrotors keeping a coloured target centred at a set distance."""

    num_actions = 4

    def __init__(self, cfg: EnvConfig, servo: ServoModel | None = None, keep_final_obs: bool = False):
        """`keep_final_obs`: also keep each step's observation before the auto-reset (`obs_final`), for
        wrappers whose API returns the last observation of an episode (Gymnasium)."""
        validate_env_config(cfg)
        self.keep_final_obs = keep_final_obs
        self.cfg = cfg
        self.device = cfg.device
        self.num_envs = cfg.num_envs
        self.max_episode_length = cfg.sim.max_episode_steps
        self.servo = servo if servo is not None else build_servo_model(cfg)
        self.model = self.servo.model
        self._build_physics()
        self._allocate_state()
        self._allocate_observations()
        self.events = Events(self.servo, self.num_envs, self.device, self.cam_mount_b)
        self.perception = make_perception(self.servo, cfg.perception, self.num_envs, self.device)
        self.perception.full_frame = self.image is not None
        self.realism = Realism(cfg, self.servo, self.num_envs, self.device, self.consts, self.rng_state.numpy(),
                               self.perception)
        if cfg.conditions.focal_scale != 1.0:
            self.perception.set_focal_scale(cfg.conditions.focal_scale)
        self._graph = None
        self._physics_graph = None
        if wp.get_device(self.device).is_cuda:
            torch.cuda.set_stream(wp.stream_to_torch(wp.get_stream(self.device)))
        self.reset()
        if self._graph_capturable():
            self._graph = self._capture(self._simulate)

    def _build_physics(self) -> None:
        """The solver, the two states it steps between, and the task's kernel parameters."""
        cfg = self.cfg
        if cfg.sim.solver == "xpbd":
            self.solver = newton.solvers.SolverXPBD(self.model, iterations=1, angular_damping=0.0)
        else:
            self.solver = newton.solvers.SolverSemiImplicit(self.model, angular_damping=0.0)
        self.states = [self.model.state(), self.model.state()]
        self.control = self.model.control()
        self.consts = make_task_consts(cfg, self.servo)
        self.params = wp.zeros(1, dtype=RuntimeParams, device=self.device)
        self._params_written = None  # the (task, conditions) in `params` (`_write_params`)
        self.task_params = cfg.task
        self.conditions = cfg.conditions
        self._write_params()
        cam = self.servo.scene.camera
        self.cam_mount_b = wp.transform(wp.vec3(*cam.mount_pos_b), wp.quat(*cam.mount_quat_b))

    def _zeros(self, *shape, dtype=wp.float32) -> wp.array:
        return wp.zeros(shape if len(shape) > 1 else shape[0], dtype=dtype, device=self.device)

    def _allocate_state(self) -> None:
        """Per-environment action, body-state, episode and reward buffers (allocated once)."""
        z, n = self._zeros, self.num_envs
        self.actions = z(n, 4)  # (N, 4) policy action
        self.smoothed = z(n, 4)  # (N, 4) smoothed, clipped action a~
        self.wrench_b = z(n, dtype=wp.spatial_vector)  # (N,) body-frame (force, torque) [N, N m]
        self.body = {
            "pos_w": z(n, dtype=wp.vec3),  # (N, 3) [m]
            "lin_vel_b": z(n, dtype=wp.vec3),  # (N, 3) [m/s]
            "ang_vel_b": z(n, dtype=wp.vec3),  # (N, 3) [rad/s]
            "gravity_b": z(n, dtype=wp.vec3),  # (N, 3) unit
            "target_pos_b": z(n, dtype=wp.vec3),  # (N, 3) [m]
            "cam_xform_w": z(n, dtype=wp.transform),  # (N,)
        }
        self.target_anchor_w = z(n, dtype=wp.vec3)  # (N, 3) target reset position [m]
        self.episode_length = z(n, dtype=wp.int32)  # (N,) policy steps in the current episode
        self.episodes_done = z(n, dtype=wp.int32)  # (N,) finished episodes since the last reset()
        self.ep_acc = z(n, EPISODE_FIELDS)  # (N, E) running episode record
        self.ep_last = z(n, EPISODE_FIELDS)  # (N, E) last finished episode
        self.ep_first = z(n, EPISODE_FIELDS)  # (N, E) first finished episode (evaluation)
        self.reward = z(n)  # (N,)
        self.terms = z(n, len(REWARD_TERMS))  # (N, 5) weighted reward terms x dt
        self.done = z(n)  # (N,)
        self.time_out = z(n)  # (N,)
        self.reset_mask = z(n, dtype=wp.int32)  # (N,) 1 where reset this step
        self.all_envs = wp.empty(0, dtype=wp.int32, device=self.device)  # an empty mask selects every environment
        self.episode_log = EpisodeLog(self.device)
        self.rng_state = wp.array(seed_rng_states(self.cfg.seed, n), dtype=wp.uint32, device=self.device)
        t = wp.to_torch
        self.actions_t, self.reward_t, self.done_t = t(self.actions), t(self.reward), t(self.done)
        self.time_out_t, self.episode_length_t = t(self.time_out), t(self.episode_length)

    def _allocate_observations(self) -> None:
        """The observation buffers and the two alternating TensorDicts the step hands out."""
        z, n, cfg = self._zeros, self.num_envs, self.cfg
        columns = POLICY_COLUMNS[cfg.obs]
        self.policy_columns = wp.array(np.array(columns, dtype=np.int32), dtype=wp.int32, device=self.device)
        self.num_obs = len(columns)
        self.num_critic_obs = self.num_obs + (PRIVILEGED_DIM if cfg.privileged_critic else 0)
        self.obs_full = z(n, OBS_FULL_DIM)  # (N, 12) the full observation (the classical controllers read this)
        self.obs_policy = z(n, self.num_obs)  # (N, D)
        self.obs_critic = z(n, self.num_critic_obs)  # (N, Dc)
        if self.keep_final_obs:  # (N, 12), (N, D), (N, Dc): the observation of the state before the reset
            self.obs_final = [z(n, OBS_FULL_DIM), z(n, self.num_obs), z(n, self.num_critic_obs)]
        self.memory = (z(n, dtype=wp.vec3), z(n))  # (N, 3), (N,): the last visible observed cue, time since [s]
        self.obs_full_t = wp.to_torch(self.obs_full)
        cam = self.servo.scene.camera
        self.image = z(n, 1, cam.height, cam.width) if cfg.obs in IMAGE_VARIANTS else None  # (N, 1, H, W) the mask
        self._obs_src = {"policy": wp.to_torch(self.obs_policy), "critic": wp.to_torch(self.obs_critic)}
        if self.image is not None:
            self._obs_src["image"] = wp.to_torch(self.image)
        # rsl-rl keeps a reference to the observations it acted on until after the next step: alternate
        # between two output buffers so a step never overwrites them.
        self._obs_out = [TensorDict({k: torch.zeros_like(v) for k, v in self._obs_src.items()}, batch_size=[n])
                         for _ in range(2)]
        self._flip = 0

    def _capture(self, fn):
        """`fn`'s launches as one graph (a CUDA graph, or on a CPU Warp's recorded launches), or None where capture
        is not possible."""
        try:
            with wp.ScopedCapture(device=self.device) as capture:
                fn()
            return capture.graph
        except Exception as exc:  # e.g. a solver or renderer that syncs with the host
            warnings.warn(f"graph capture failed ({type(exc).__name__}: {exc}); stepping without a graph")
            return None

    # ----------------------------------------------------------------------------------------------
    # rsl-rl VecEnv contract
    @property
    def episode_length_buf(self) -> torch.Tensor:
        """(N,) int32 policy steps taken in the current episode."""
        return self.episode_length_t

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.episode_length_t.copy_(value)

    def get_observations(self) -> TensorDict:
        return self._obs_out[self._flip]

    def step(self, actions: torch.Tensor, live: bool = False) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Advance every environment by one policy step (decimation physics substeps). `live`: launch the step's
        kernels one by one even where the step has a graph (for a caller capturing it into a CUDA graph of its own:
        a graph cannot be launched on a capturing stream)."""
        self.actions_t.copy_(actions)
        if self._graph is not None and not live:
            wp.capture_launch(self._graph)
        else:
            self._simulate()
        extras = {"time_outs": self.time_out_t, "log": self.episode_log.snapshot()}
        return self._publish_obs(), self.reward_t, self.done_t, extras

    # ----------------------------------------------------------------------------------------------
    # run-time changes (between steps)
    def set_task_params(self, task: TaskParams) -> None:
        """Change the curriculum-controlled parameters (SPEC 5) without a rebuild."""
        self.task_params = task
        self._write_params()

    def set_conditions(self, conditions: ConditionsConfig) -> None:
        """Change target motion, perturbations and focal scale (SPEC 7) without a rebuild."""
        validate_env_config(type(self.cfg)(**{**self.cfg.__dict__, "conditions": conditions}))
        if conditions.occlusion_s > 0.0 and self.servo.occluder_body < 0:
            raise ConfigError("conditions.occlusion_s needs an occluder: build the environment with occlusion_s > 0")
        self.conditions = conditions
        self._write_params()
        self.perception.set_focal_scale(conditions.focal_scale)

    def reset(self, seed: int | None = None, rng_states: np.ndarray | None = None) -> TensorDict:
        """Reset every environment and clear the evaluation records. With `seed`, reseed first (`seed_rng_states`);
        with `rng_states`, start each environment's RNG stream from its given (num_envs,) uint32 state (e.g. the
        same initial conditions for several groups of environments)."""
        if seed is not None:
            self.rng_state.assign(seed_rng_states(seed, self.num_envs))
        if rng_states is not None:
            self.rng_state.assign(np.asarray(rng_states, dtype=np.uint32).reshape(self.num_envs))
        if seed is not None or rng_states is not None:
            self.realism.reseed(self.rng_state.numpy())
        self.done.fill_(1.0)
        self.episodes_done.zero_()
        self.ep_first.zero_()
        self.ep_last.zero_()
        self.episode_log.clear()
        self.time_out.zero_()
        self._reset_done()
        self.perception.compute(self.states[0], self.body["cam_xform_w"], fresh=True)
        self._sense(self.reset_mask)
        self._observe()
        self.done.zero_()
        wp.synchronize_device(self.device)
        return self._publish_obs()

    def reset_idx(self, env_ids) -> TensorDict:
        """Re-draw the drone and target of the environments `env_ids` (their episodes start again) and refresh the
        observations; every other environment stays bit-identical."""
        mask = np.zeros(self.num_envs, dtype=np.float32)
        mask[np.asarray(env_ids, dtype=np.int64)] = 1.0
        self.done.assign(mask)
        self._reset_done()
        self.perception.compute(self.states[0], self.body["cam_xform_w"], self.reset_mask, fresh=True)
        self._sense(self.reset_mask)
        self._observe()
        self.done.zero_()
        return self._publish_obs()

    def place(self, drone_pos_w, target_pos_w, drone_quat_xyzw=None, lin_vel_w=None, ang_vel_w=None,
              fresh: bool = True) -> TensorDict:
        """Put every drone and target at the given poses (arrays of num_envs rows, world frame, [m], [m/s],
        [rad/s]) and refresh the cues and observations. For tests, scripted evaluations and replays; `fresh` False
        takes the frame as the next of a sequence (a `nearest` blob rule then goes on with its track)."""
        n, sv = self.num_envs, self.servo
        state = self.states[0]
        q = state.body_q.numpy()
        qd = state.body_qd.numpy()
        drone = np.arange(n) * sv.bodies_per_world + sv.drone_body
        target = np.arange(n) * sv.bodies_per_world + sv.target_body
        q[drone, :3] = np.asarray(drone_pos_w, dtype=np.float32).reshape(n, 3)
        q[drone, 3:] = [0, 0, 0, 1] if drone_quat_xyzw is None else np.asarray(drone_quat_xyzw).reshape(n, 4)
        q[target, :3] = np.asarray(target_pos_w, dtype=np.float32).reshape(n, 3)
        q[target, 3:] = [0, 0, 0, 1]
        qd[drone, :3] = 0.0 if lin_vel_w is None else np.asarray(lin_vel_w).reshape(n, 3)
        qd[drone, 3:] = 0.0 if ang_vel_w is None else np.asarray(ang_vel_w).reshape(n, 3)
        qd[target] = 0.0
        state.body_q.assign(q)
        state.body_qd.assign(qd)
        self.target_anchor_w.assign(np.asarray(target_pos_w, dtype=np.float32).reshape(n, 3))
        self.events.restart(self.all_envs, self.params, self.consts, self.target_anchor_w, self.rng_state, state,
                            draw=False)
        self._body_state(self.all_envs)
        self.perception.compute(state, self.body["cam_xform_w"], fresh=fresh)
        self._sense(self.all_envs)  # the sensors' history restarts at the placed state
        self._observe()
        return self._publish_obs()

    def render_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """Whole-frame RGB (N, H, W, 3) uint8 and forward depth (N, H, W) [m] of the current state; the
        rasterised path draws every pixel for this (training draws only the target's region)."""
        p = self.perception
        p.render(self.states[0], self.body["cam_xform_w"], p.no_mask, full_frame=True)
        rgba = p.color.numpy().view(np.uint8).reshape(self.num_envs, p.height, p.width, 4)
        return rgba[..., :3].copy(), p.depth.numpy().copy()

    def step_physics(self, actions: torch.Tensor) -> None:
        """Only the physics of a step (actions -> decimation x (wrench, substep)): no target motion, cue, reward,
        reset or observation. For benchmarks; on CUDA one captured graph, like `step`."""
        self.actions_t.copy_(actions)
        if self._graph is not None and self._physics_graph is None:
            self._physics_graph = self._capture(self._physics)
        if self._physics_graph is not None:
            wp.capture_launch(self._physics_graph)
        else:
            self._physics()

    def compute_rewards(self) -> None:
        """The step's reward stage on the current body state and cue: `reward`, `terms`, `done`, `time_out` and the
        episode records (for tests and tools that set those buffers themselves)."""
        sv, state = self.servo, self.states[0]
        launch_compute_rewards(state, sv.bodies_per_world, sv.drone_body, self.body, self.perception.cue,
                               self.perception.on_target, self.params, self.consts, self.episode_length, self.ep_acc, self.episodes_done, self.reward, self.terms, self.done,
                               self.time_out, self.ep_last, self.ep_first, self.episode_log.step_log)
        self.episode_log.summarise()

    # ----------------------------------------------------------------------------------------------
    # the step
    def _simulate(self) -> None:
        self._physics()
        self._after_physics()

    def _physics(self) -> None:
        """Actions -> decimation x (wrench, solver substep); the new state ends in `states[0]`."""
        cfg = self.cfg
        s = self.states
        self.episode_log.step_log.zero_()
        r = self.realism
        launch_process_actions(r.actions_in(self.actions), self.params, self.consts, self.rng_state, self.smoothed,
                               self.smoothed, self.wrench_b)
        r.begin_step(self.wrench_b)
        for k in range(cfg.sim.decimation):
            src, dst = s[k % 2], s[(k + 1) % 2]
            if r.acts:  # rotors, drag, wind
                r.apply_wrench(src, self.wrench_b, self.servo.bodies_per_world, self.servo.drone_body)
            else:
                launch_apply_body_wrench(src, self.wrench_b, self.servo.bodies_per_world, self.servo.drone_body)
            self.solver.step(src, dst, self.control, None, cfg.sim.physics_dt_s)
        if cfg.sim.decimation % 2 == 1:
            wp.copy(s[0].body_q, s[1].body_q)
            wp.copy(s[0].body_qd, s[1].body_qd)

    def _after_physics(self) -> None:
        """Target motion, body state, cue, rewards and dones, resets, observations."""
        state = self.states[0]
        self.events.move(self.target_anchor_w, self.episode_length, self.params, self.consts, state)
        self._body_state(self.all_envs)
        self.perception.compute(state, self.body["cam_xform_w"])
        self.compute_rewards()
        self._sense()  # every environment's sensors take this step's sample
        if self.keep_final_obs:
            self._observe(*self.obs_final, commit=False)
        self._reset_done()
        self.perception.compute(state, self.body["cam_xform_w"], self.reset_mask, fresh=True)
        self._sense(self.reset_mask)  # a reset environment's sensors start again at its new state
        self._observe()

    def _reset_done(self) -> None:
        """Re-draw the environments flagged in `done`, then refresh their body state."""
        sv, state = self.servo, self.states[0]
        launch_reset_envs(self.done, self.params, self.consts, sv.bodies_per_world, sv.drone_body, sv.target_body,
                          self.rng_state, state, self.smoothed, self.ep_acc, self.episode_length, self.target_anchor_w,
                          self.reset_mask)
        self.realism.on_reset(self.reset_mask, self.rng_state)
        self.events.restart(self.reset_mask, self.params, self.consts, self.target_anchor_w, self.rng_state, state)
        self._body_state(self.reset_mask)

    def _body_state(self, env_mask) -> None:
        """The body state and camera transform of the environments in `env_mask` (empty: every one), the camera
        turned by its randomised pitch where that is on."""
        sv = self.servo
        launch_compute_body_state(self.states[0], sv.bodies_per_world, sv.drone_body, sv.target_body, self.cam_mount_b,
                                  env_mask, self.body)
        self.realism.turn_cameras(env_mask, self.body["cam_xform_w"])

    def _sense(self, reset_mask=None) -> None:
        """The sensors (with realism on): advance every environment one step, or refill those of `reset_mask`."""
        self.realism.sense(self.body, self.perception.cue, self.episode_length, self.rng_state, reset_mask)

    def _observe(self, obs_full=None, obs_policy=None, obs_critic=None, commit: bool = True) -> None:
        """Observations of the current state (as sensed, with realism on) into the given buffers (default: the step's
        outputs); `commit` False leaves the cue memory as it was."""
        body, cue = self.realism.observed(self.body, self.perception.cue)
        launch_compute_observations(body, cue, self.params, self.consts, self.policy_columns, self.episode_length,
                                    commit, self.rng_state, self.memory, self.obs_full if obs_full is None else obs_full,
                                    self.obs_policy if obs_policy is None else obs_policy,
                                    self.obs_critic if obs_critic is None else obs_critic)
        if self.image is not None and obs_full is None:
            self.perception.write_mask(self.image)

    def _publish_obs(self) -> TensorDict:
        self._flip ^= 1
        out = self._obs_out[self._flip]
        for key, src in self._obs_src.items():
            out[key].copy_(src)
        return out

    @property
    def log_keys(self) -> tuple[str, ...]:
        """The names of `extras["log"]`, in the order of `log_tensor`."""
        return self.episode_log.keys

    @property
    def log_tensor(self) -> torch.Tensor:
        """Every value of `extras["log"]` as one device tensor, updated in place by each step (no copy)."""
        return self.episode_log.tensor

    @property
    def rotor_thrust(self) -> wp.array | None:
        """(N, 4) each rotor's thrust [N] with the rotor actuator (`env.vehicle.actuator`), else None."""
        return self.realism.rotor_thrust

    @property
    def graphed(self) -> bool:
        """Whether each step is one captured graph (CUDA's, or Warp's CPU graph)."""
        return self._graph is not None

    def _graph_capturable(self) -> bool:
        dev, sim = wp.get_device(self.device), self.cfg.sim
        if dev.is_cuda:
            return sim.use_cuda_graph and wp.is_mempool_enabled(dev)
        return sim.cpu_graph

    def _write_params(self) -> None:
        """The run-time parameters onto the device, unless they are those written last (a curriculum at its end sets
        the same task every iteration; on a GPU the write is a synchronous copy of ~0.6 ms, with the device idle)."""
        key = (self.task_params, self.conditions)
        if key == self._params_written:
            return
        self.params.assign([make_runtime_params(self.task_params, self.conditions, self.cfg.sim.policy_dt_s)])
        self._params_written = key

    @property
    def hover_action(self) -> float:
        """a_T that holds altitude: 2 / rho - 1."""
        return 2.0 / self.servo.scene.thrust_to_weight - 1.0
