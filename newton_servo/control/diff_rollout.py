"""A differentiable servo rollout: T policy steps of a classical controller on a `wp.Tape`.

Every substep has its own Newton state (XPBD, whose backward pass matches finite differences for a
free body; see tests), every policy step its own body-state, cue, action and smoothing buffers, so the
tape can run the whole rollout backward. The loss is the episode's servo reward, negated and averaged
over environments; its gradient reaches the 12 controller gains and the initial state.

Memory is linear in T (a few kilobytes per environment and step), so the full 500-step horizon fits
without checkpointing at the batch sizes used here. Over long horizons the gradient of a closed loop
grows with the loop's sensitivity; `gradient_tune` therefore works on truncated windows.
"""

from __future__ import annotations

import dataclasses

import newton
import numpy as np
import warp as wp

from newton_servo.config import EnvConfig, TaskParams
from newton_servo.control.controllers import GAIN_NAMES, ServoGains
from newton_servo.control.diff_realism import DiffRealism, realism_on
from newton_servo.kernels.body_state import launch_compute_body_state
from newton_servo.kernels.diff import (
    launch_accumulate_servo_loss,
    launch_compute_analytic_cue,
    launch_compute_servo_action,
    launch_hold_crashed_drones,
)
from newton_servo.kernels.dynamics import launch_apply_body_wrench, launch_process_actions
from newton_servo.kernels.params import RuntimeParams
from newton_servo.kernels.records import EPISODE_FIELDS, REWARD_TERMS
from newton_servo.kernels.task import launch_reset_envs
from newton_servo.sim.env import seed_rng_states
from newton_servo.sim.model import build_servo_model
from newton_servo.sim.task_params import make_runtime_params, make_task_consts

BODY_KEYS = ("pos_w", "lin_vel_b", "ang_vel_b", "gravity_b", "target_pos_b", "cam_xform_w")


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    num_envs: int = 64
    horizon: int = 100
    """Policy steps on the tape."""
    depth_control: bool = True
    """Classical 3D (True) or 2D (False)."""
    edge_softness_px: float = 2.0
    """Width of the logistic ramp of the soft visibility at the image borders [px]."""
    crash_weight: float = 0.0
    """The cost of a crash in the loss (`newton_servo.kernels.diff.accumulate_servo_loss`); 0: SPEC 4's reward."""
    depth_pull: float = 0.0
    """A pull towards the set distance in the loss alone, per m of depth error per second (the same kernel's); 0:
    none."""
    height_pull: float = 0.0
    """The weight, in the loss alone, of the squared height outside the safe band per second (the same kernel's); 0:
    none."""
    center_pull: float = 0.0
    """A pull towards the image centre in the loss alone, per unit of |(u, v)| per second (the same kernel's); 0:
    none."""
    hold_crashed: bool = False
    """Hold a drone at rest where it is from the policy step after its crash to the window's end
    (`newton_servo.kernels.diff.hold_crashed_drones`); False: it flies on under its actions."""


class DiffRollout:
    """Holds the model and all per-step buffers; `loss(gains)` runs forward, `gradient` forward and back."""

    def __init__(self, env_cfg: EnvConfig, cfg: RolloutConfig):
        self.cfg = cfg
        self.env_cfg = env_cfg = dataclasses.replace(env_cfg, num_envs=cfg.num_envs)
        dev = env_cfg.device
        self.servo = build_servo_model(env_cfg, requires_grad=True)
        self.model = self.servo.model
        self.solver = newton.solvers.SolverXPBD(self.model, iterations=1, angular_damping=0.0)
        self.dec = env_cfg.sim.decimation
        n, T = cfg.num_envs, cfg.horizon
        self.states = [self.model.state(requires_grad=True) for _ in range(T * self.dec + 1)]
        self.stepped = [self.model.state(requires_grad=True) for _ in range(T * self.dec)] \
            if cfg.hold_crashed else None
        """`hold_crashed`: each substep's solver output, before the crashed drones are held."""
        self.control = self.model.control()
        self.consts = make_task_consts(env_cfg, self.servo)
        self.params = wp.array([make_runtime_params(TaskParams(), env_cfg.conditions, env_cfg.sim.policy_dt_s)], dtype=RuntimeParams, device=dev)
        cam = self.servo.scene.camera
        self.mount = wp.transform(wp.vec3(*cam.mount_pos_b), wp.quat(*cam.mount_quat_b))
        self.intrinsics = wp.array([wp.vec4(*cam.intrinsics(env_cfg.conditions.focal_scale))], dtype=wp.vec4, device=dev)
        z = lambda *shape, dtype=float: wp.zeros(shape if len(shape) > 1 else shape[0], dtype=dtype, device=dev,  # noqa: E731
                                                 requires_grad=True)
        types = {"cam_xform_w": wp.transform}
        self.body = [{k: z(n, dtype=types.get(k, wp.vec3)) for k in BODY_KEYS} for _ in range(T + 1)]
        self.realism = DiffRealism(env_cfg, self.servo, n, T, self.consts, seed_rng_states(0, n)) \
            if realism_on(env_cfg) else None
        """The rotors, wind, sensing and randomised vehicles (`newton_servo.control.diff_realism`); None: SPEC 3's
        ideal vehicle."""
        H = self.realism.history if self.realism is not None else 0
        self.cue_rows = z(H + T + 1, n, dtype=wp.vec4)
        """Step t's cue at row H + t, after H rows of the window before (what a latency and a camera rate read)."""
        self.cue = [self.cue_rows[H + t] for t in range(T + 1)]
        self.actions = [z(n, 4) for _ in range(T)]
        self.smoothed = [z(n, 4) for _ in range(T + 1)]
        self.wrench = [z(n, dtype=wp.spatial_vector) for _ in range(T)]
        self.gains = z(len(GAIN_NAMES))
        self.loss = z(1)
        self.terms = wp.zeros((n, len(REWARD_TERMS)), dtype=float, device=dev)
        self.alive = [wp.ones(n, dtype=float, device=dev) for _ in range(T + 1)]
        """Step t's 1 for a drone still flying, 0 after it crashed in this window (its return ends there)."""
        self.rewards = [wp.zeros(n, dtype=float, device=dev) for _ in range(T)]
        """The reward r_t of the step into state t + 1 (SHAC's per-step critic targets)."""
        self.rng = wp.zeros(n, dtype=wp.uint32, device=dev)
        self.all_envs = wp.empty(0, dtype=wp.int32, device=dev)
        self.target_pos_w = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.a_hover = 2.0 / self.servo.scene.thrust_to_weight - 1.0
        self.desired = env_cfg.reward.desired_depth_m / env_cfg.perception.depth_range_m
        self.tape: wp.Tape | None = None
        """The tape `record` runs the rollout on (None off it): for a step that records a function of its own."""

    def reset(self, seed: int) -> None:
        """Draw initial drone and target states as the environment's reset does (SPEC 1)."""
        n, sv, dev = self.cfg.num_envs, self.servo, self.env_cfg.device
        self.rng.assign(seed_rng_states(seed, n))
        scratch = [wp.zeros((n, 4), device=dev), wp.zeros((n, EPISODE_FIELDS), device=dev),
                   wp.zeros(n, dtype=wp.int32, device=dev), wp.zeros(n, dtype=wp.vec3, device=dev),
                   wp.zeros(n, dtype=wp.int32, device=dev)]
        launch_reset_envs(wp.ones(n, dtype=float, device=dev), self.params, self.consts, sv.bodies_per_world,
                          sv.drone_body, sv.target_body, self.rng, self.states[0], *scratch)
        self.target_pos_w.assign(scratch[3].numpy())
        if self.realism is not None:
            self.realism.reseed(seed_rng_states(seed, n))
            self.realism.on_reset(scratch[4], self.rng)
            self.realism.prepare(np.zeros(n, dtype=np.int64), scratch[4], self.rng)

    def set_task(self, task: TaskParams) -> None:
        """The task parameters (a curriculum's) that the next resets draw from and the action processing reads, in
        place (a recorded window graph reads the same array)."""
        c = self.env_cfg
        wp.copy(self.params, wp.array([make_runtime_params(task, c.conditions, c.sim.policy_dt_s)],
                                      dtype=RuntimeParams, device=c.device))

    def set_initial(self, body_q: np.ndarray, body_qd: np.ndarray) -> None:
        self.states[0].body_q.assign(body_q)
        self.states[0].body_qd.assign(body_qd)
        q = body_q.reshape(self.cfg.num_envs, self.servo.bodies_per_world, 7)
        self.target_pos_w.assign(q[:, self.servo.target_body, :3].copy())

    def observe(self, t: int) -> None:
        """Body state and analytic cue of policy step `t` (its state is `states[t * decimation]`)."""
        sv, pc = self.servo, self.env_cfg.perception
        launch_compute_body_state(self.states[t * self.dec], sv.bodies_per_world, sv.drone_body, sv.target_body,
                                  self.mount, self.all_envs, self.body[t])
        cam = sv.scene.camera
        launch_compute_analytic_cue(self.body[t]["cam_xform_w"], self.target_pos_w, self.intrinsics, sv.target_radius_m,
                                    cam.width, cam.height, pc.depth_range_m, self.cfg.edge_softness_px, self.cue[t])

    def forward(self, horizon: int | None = None) -> None:
        """Run the rollout (record it by calling inside a `wp.Tape`)."""
        T = self.cfg.horizon if horizon is None else horizon
        n, dt = self.cfg.num_envs, self.env_cfg.sim.physics_dt_s
        sv = self.servo
        self.loss.zero_()
        self.terms.zero_()
        self.alive[0].fill_(1.0)
        self.begin()
        self.observe(0)
        for t in range(T):
            actions = self.act(t)
            if self.realism is not None:  # the action latency's delay
                actions = self.realism.delay_action(t, actions)
            launch_process_actions(actions, self.params, self.consts, self.rng, self.smoothed[t],
                                   self.smoothed[t + 1], self.wrench[t])
            if self.realism is not None:
                self.realism.begin_step(t, self.wrench[t])
            for k in range(self.dec):
                i = t * self.dec + k
                if self.realism is not None:
                    self.realism.apply_wrench(t, i, self.states[i], self.wrench[t])
                else:
                    launch_apply_body_wrench(self.states[i], self.wrench[t], sv.bodies_per_world, sv.drone_body)
                if self.stepped is None:
                    self.solver.step(self.states[i], self.states[i + 1], self.control, None, dt)
                else:  # the drones that crashed in an earlier step stay where they are
                    self.solver.step(self.states[i], self.stepped[i], self.control, None, dt)
                    launch_hold_crashed_drones(self.stepped[i], self.states[i], self.alive[t], sv.bodies_per_world,
                                               sv.drone_body, self.states[i + 1])
            self.observe(t + 1)
            launch_accumulate_servo_loss(self.body[t + 1], self.cue[t + 1], self.consts, 1.0 / n, self.cfg.crash_weight,
                                         self.cfg.depth_pull, self.cfg.height_pull, self.cfg.center_pull,
                                         self.alive[t], self.alive[t + 1], self.rewards[t], self.loss, self.terms)
        self.end(T)

    def begin(self) -> None:
        """Before a rollout: the smoothed action starts at zero (a fresh episode's)."""
        self.smoothed[0].zero_()

    def act(self, t: int):
        """The (N, 4) action of policy step `t`: the classical servo law with the gains (`self.gains`)."""
        g = ServoGains()
        launch_compute_servo_action(self.body[t], self.cue[t], self.cue[max(t - 1, 0)], 1.0 if t > 0 else 0.0,
                                    self.gains, wp.vec4(g.s_u, g.s_v, g.s_r, g.s_p), g.s_d,
                                    1.0 if self.cfg.depth_control else 0.0, self.a_hover, self.desired,
                                    self.env_cfg.sim.policy_dt_s, g.thrust_limit, g.moment_limit, self.actions[t])
        return self.actions[t]

    def end(self, horizon: int) -> None:
        """After the rollout's last step (nothing for the classical law)."""

    def record(self, horizon: int | None = None) -> wp.Tape:
        """Run the rollout on a new tape and return it (`tape.backward(loss=self.loss)` next)."""
        self.tape = wp.Tape()
        try:
            with self.tape:
                self.forward(horizon)
            return self.tape
        finally:
            self.tape = None

    def loss_at(self, gains: np.ndarray, horizon: int | None = None) -> float:
        self.gains.assign(np.asarray(gains, dtype=np.float32))
        self.forward(horizon)
        return float(self.loss.numpy()[0])

    def gradient(self, gains: np.ndarray, horizon: int | None = None) -> tuple[float, np.ndarray, dict]:
        """(loss, d loss / d gains, d loss / d initial state {body_q, body_qd}) of one rollout."""
        self.gains.assign(np.asarray(gains, dtype=np.float32))
        tape = self.record(horizon)
        tape.backward(loss=self.loss)
        out = (float(self.loss.numpy()[0]), self.gains.grad.numpy().astype(np.float64).copy(),
               {"body_q": self.states[0].body_q.grad.numpy().copy(), "body_qd": self.states[0].body_qd.grad.numpy().copy()})
        tape.zero()
        return out
