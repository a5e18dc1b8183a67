"""The actor's MLP in the differentiable rollout (issue 29): T policy steps on a `wp.Tape` whose loss gradient
reaches the actor's weights, over windows that continue each other's episodes.

`PolicyRollout` is `DiffRollout` (XPBD, the analytic cue with its soft visibility, the servo reward's terms) with the
classical law replaced by the actor (the observation kernel of `newton_servo.kernels.policy_net`, then the layers
of `newton_servo.rl.tape_mlp`), then the environment's action processing (clip and smoothing). A window starts
where the last one ended (the states, the smoothed action); `advance` carries them over and re-draws the environments
whose episode ended (a crash by the environment's bounds in any step of the window, or the episode's length), as the
environment's reset does.

With `exploration_std` > 0 the actor is SHAC's Gaussian one, reparameterised: each step's action is the layers'
output plus noise of that std, drawn for the whole window before it (off the tape, from a stream of its own, so the
resets' draws are those of a run without it), so the gradient flows through the mean and the window replays as
graphs unchanged. An evaluation flies the mean.
"""

from __future__ import annotations

import time

import numpy as np
import torch
import warp as wp

from newton_servo.config import EnvConfig
from newton_servo.control.diff_rollout import DiffRollout, RolloutConfig
from newton_servo.kernels.policy_net import launch_add_action_noise, launch_compute_policy_obs, launch_draw_action_noise
from newton_servo.kernels.records import EPISODE_FIELDS, OBS_FULL_DIM
from newton_servo.kernels.task import launch_reset_envs
from newton_servo.rl.tape_mlp import TapeMLP
from newton_servo.rl.window_graph import WindowGraphs


class PolicyRollout(DiffRollout):
    """`horizon` policy steps of the actor (`hidden_dims`, `activation`) on the tape (module doc)."""

    def __init__(self, env_cfg: EnvConfig, cfg: RolloutConfig, hidden_dims: tuple[int, ...], activation: str,
                 window_graph: bool = False, exploration_std: float = 0.0):
        """`window_graph`: replay each full window as Warp graphs, CPU or CUDA (`newton_servo.rl.window_graph`):
        the second `record()` records them, every later one replays them. `exploration_std`: the std of the
        Gaussian added to every raw action in training windows (module doc); 0: the deterministic actor."""
        super().__init__(env_cfg, cfg)
        n, T, dev = cfg.num_envs, cfg.horizon, env_cfg.device
        if wp.get_device(dev).is_cuda:  # the layers' torch kernels on Warp's stream, in order with its launches
            torch.cuda.set_stream(wp.stream_to_torch(wp.get_stream(dev)))

        def z(*shape):
            return wp.zeros(shape, dtype=float, device=dev, requires_grad=True)

        self.dims = (OBS_FULL_DIM, *hidden_dims, 4)
        self.obs = [z(n, OBS_FULL_DIM) for _ in range(T)]
        self.mlp = TapeMLP(self.dims, activation, self.obs, dev)
        self.episode_length = np.zeros(n, dtype=np.int64)
        self._wp_length = wp.zeros(n, dtype=wp.int32, device=dev)
        self._ep_acc = wp.zeros((n, EPISODE_FIELDS), dtype=float, device=dev)
        self._mask = wp.zeros(n, dtype=wp.int32, device=dev)
        self._done = wp.zeros(n, dtype=float, device=dev)
        self.obs_end = z(n, OBS_FULL_DIM)
        """The observation at the window's end (on the tape: a critic's value of it back-propagates)."""
        self.window_graph = bool(window_graph)
        self._graphs: WindowGraphs | None = None
        self._windows = 0
        self.exploration_std = float(exploration_std)
        if self.exploration_std < 0.0:
            raise ValueError(f"exploration_std must be >= 0, got {exploration_std}")
        self.noise = wp.zeros((T, n, 4), dtype=float, device=dev)
        """The window's exploration noise, (T, N, 4), drawn before it (`start`, `advance`)."""
        self.noisy = [z(n, 4) for _ in range(T)] if self.exploration_std > 0.0 else []
        self._noise_rng = wp.zeros(n, dtype=wp.uint32, device=dev)

    # the actor's parameters, in torch's nn.Linear layout: [W0, b0, W1, b1, ...]
    def set_parameters(self, params: list[np.ndarray]) -> None:
        for a, p in zip(self.mlp.parameter_arrays(), params, strict=True):
            a.assign(np.asarray(p, dtype=np.float32))

    def parameters(self) -> list[np.ndarray]:
        return [a.numpy().copy() for a in self.mlp.parameter_arrays()]

    def parameter_grads(self) -> list[np.ndarray]:
        return [a.grad.numpy().copy() for a in self.mlp.parameter_arrays()]

    def start(self, seed: int) -> None:
        """Every environment at a fresh episode's start (SPEC 1's reset draw)."""
        self.reset(seed)
        self.smoothed[0].zero_()
        self.episode_length[:] = 0
        if self.exploration_std > 0.0:
            ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0xE4A1])  # (not the resets' stream)
            self._noise_rng.assign(ss.generate_state(self.cfg.num_envs, dtype=np.uint32))
            self._draw_noise()

    def _draw_noise(self) -> None:
        if self.exploration_std > 0.0:
            launch_draw_action_noise(self.exploration_std, self._noise_rng, self.noise)

    def warm_up(self, seed: int) -> float:
        """Compile and load every kernel of a window, forward, backward and `advance`, with the current parameters
        (with `window_graph`, a second window records the graphs), and then `start(seed)`: what follows is what would
        have followed `start(seed)` alone (tested), so a training time limit counts training, not compilation or
        recording. Returns the seconds it took."""
        t0 = time.perf_counter()
        self.start(seed)
        for _ in range(2 if self.window_graph else 1):  # with `window_graph` the second records the graphs
            tape = self.record()
            tape.backward(loss=self.loss)
            tape.zero()
            self.advance()
        self.restart(seed)
        wp.synchronize_device(self.env_cfg.device)
        return time.perf_counter() - t0

    def restart(self, seed: int) -> None:
        """`start(seed)` with the actor's gradients cleared: a warmed-up rollout as `warm_up(seed)` leaves it, so a
        run after another on the same rollout goes as it would on a fresh one (tested)."""
        self.start(seed)
        for a in self.mlp.parameter_arrays():
            a.grad.zero_()

    def record(self, horizon: int | None = None):
        """The window on a tape (`DiffRollout.record`); with `window_graph`, from the second full window on, the
        replayed graphs' stand-in for it (its `backward` and `zero` as the tape's)."""
        if not self.window_graph or horizon not in (None, self.cfg.horizon):
            return super().record(horizon)
        self._windows += 1
        if self._windows == 1:  # the first loads the kernels; the graphs record from the second
            return super().record(horizon)
        if self._graphs is None:
            self._graphs = WindowGraphs(self, super().record)
        return self._graphs.forward()

    def begin(self) -> None:
        """A window starts where the last one ended (`advance`): nothing to clear."""

    def act(self, t: int):
        """The actor's raw action at step `t`: its observation through the layers."""
        body, cue = self.body[t], self.cue[t]
        if self.realism is not None:  # what the vehicle senses of them (latency, camera rate, noise)
            body, cue = self.realism.sense(t, body, self.cue_rows)
        launch_compute_policy_obs(body, cue, self.obs[t])
        mean = self.mlp.forward(t, self.tape)
        if self.exploration_std == 0.0:
            return mean
        launch_add_action_noise(mean, self.noise, t, self.noisy[t])
        return self.noisy[t]

    def actions_taken(self, t: int) -> np.ndarray:
        """(N, 4) step `t`'s raw action in the last window: the actor's output, plus its exploration noise."""
        return (self.noisy[t] if self.exploration_std > 0.0 else self.mlp.outputs[t]).numpy().copy()

    def end(self, horizon: int) -> None:
        """The observation at the window's end, on the tape (`obs_end`)."""
        launch_compute_policy_obs(self.body[horizon], self.cue[horizon], self.obs_end)

    def end_height(self, horizon: int | None = None) -> np.ndarray:
        """(N,) the drone's height at the window's end [m]."""
        T = self.cfg.horizon if horizon is None else horizon
        return self.body[T]["pos_w"].numpy()[:, 2].copy()

    def flying(self, horizon: int | None = None) -> np.ndarray:
        """(N,) bool: the drones that did not crash in the window (the environment's termination bounds, checked
        each step by the loss kernel)."""
        T = self.cfg.horizon if horizon is None else horizon
        return self.alive[T].numpy() > 0.0

    def advance(self, horizon: int | None = None, resets: bool = True) -> np.ndarray:
        """Carry the window's end over as the next start; re-draw the environments whose episode ended (returns
        them, a bool (N,) array), unless `resets` is off (they fly on: an evaluation of fresh episodes)."""
        T = self.cfg.horizon if horizon is None else horizon
        end = self.states[T * self.dec]
        wp.copy(self.states[0].body_q, end.body_q)
        wp.copy(self.states[0].body_qd, end.body_qd)
        wp.copy(self.smoothed[0], self.smoothed[T])
        if self.realism is not None:
            self.realism.carry(T, self.cue_rows)
        self.episode_length += T
        done = ~self.flying(T) | (self.episode_length >= self.env_cfg.sim.max_episode_steps)
        self._mask.zero_()
        if done.any() and resets:
            self._done.assign(done.astype(np.float32))
            launch_reset_envs(self._done, self.params, self.consts, self.servo.bodies_per_world,
                              self.servo.drone_body, self.servo.target_body, self.rng, self.states[0],
                              self.smoothed[0], self._ep_acc, self._wp_length, self.target_pos_w, self._mask)
            if self.realism is not None:
                self.realism.on_reset(self._mask, self.rng)
            self.episode_length[done] = 0
        if self.realism is not None:
            self.realism.prepare(self.episode_length, self._mask, self.rng)
        self._draw_noise()
        return done
