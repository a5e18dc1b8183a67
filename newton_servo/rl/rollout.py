"""One PPO iteration's collection as one body, and on CUDA that body replayed as one CUDA graph (issue 30).

`Rollout.body` is the loop of rsl-rl's `OnPolicyRunner.learn`, `num_steps_per_env` times: the actor and critic act
(`PPO.act`), the environment steps, rsl-rl's `process_env_step` writes the transition into its storage; then our
per-step statistics kernel (`IterationLog.add_step`); with `returns` (the runner's) it ends with rsl-rl's
`compute_returns`. Nothing in it waits for the host: the environment's outputs
are fixed buffers (its observations alternate between two), its resets happen inside its step, its statistics stay
on the device. So the body, run eagerly, is rsl-rl's rollout (`tests/rl/test_rollout.py` checks its samples,
returns and losses against a verbatim copy of rsl-rl's loop on the same seed), and on one GPU it can be captured:

- the first iteration runs it eagerly on a side stream (warm-up: lazy allocations, kernel loads);
- the second captures it, the environment's kernels launched one by one into the capture (`ServoEnv.step(...,
  live=True)`: a graph cannot be launched on a capturing stream) and Warp told of the capture it joins;
- every later one is a single `graph.replay()`. What Python keeps between steps (the storage's step counter) is
  set after a replay as the body leaves it; the observations are the buffers the capture read and wrote.

The graph is on by default (`ppo.cuda_graph_rollout`), on a single CUDA device, for MLP models with a Gaussian
action distribution, without RND or symmetry; elsewhere `collect` is the body, eagerly. With the graph on, the actor
samples as mean + std * N(0, 1) (`capture_safe_sampling`): torch.normal with tensor arguments checks std >= 0 on the
host, a synchronisation that a capture refuses; the draw is the same distribution, from the same generator.
"""

from __future__ import annotations

import torch
import warp as wp
from rsl_rl.modules.distribution import GaussianDistribution

from newton_servo.rl.warp_streams import warp_joins_capture


def capture_safe_sampling(dist: GaussianDistribution) -> None:
    """Make `dist.sample()` draw mean + std * N(0, 1): the values torch.normal gives from the same generator state,
    without its host-side check of std (module doc)."""
    dist.sample = lambda: dist.mean + dist.std * torch.randn_like(dist.mean)


class Rollout:
    """The collection of a `ServoRunner`'s iteration (module doc)."""

    def __init__(self, env, alg, log, num_steps: int, graph: bool = False, returns: bool = False):
        """`returns`: the collection ends with rsl-rl's `compute_returns` (the critic's value of the last
        observations, the GAE targets, the advantages' normalisation), inside the graph where there is one: its ~230
        small kernels, launched one by one from Python, left the card waiting between the two graphs."""
        self.env, self.alg, self.log, self.num_steps = env, alg, log, int(num_steps)
        self.returns = bool(returns)
        self.graph = bool(graph) and self.graph_supported()
        if self.graph:
            capture_safe_sampling(alg.actor.distribution)
        self._graph: torch.cuda.CUDAGraph | None = None
        self._warmed_up = False
        self._obs_in = self._obs_out = None

    def graph_supported(self) -> bool:
        alg = self.alg
        return (str(alg.device).startswith("cuda") and str(self.env.device) == str(alg.device) and not alg.is_multi_gpu
                and alg.rnd is None and alg.symmetry is None and not alg.actor.is_recurrent
                and isinstance(alg.actor.distribution, GaussianDistribution)
                and not alg.critic.is_recurrent)

    def body(self, obs, live: bool = False):
        """`num_steps` steps of acting, stepping and storing (module doc); the last observations."""
        alg, env = self.alg, self.env
        for _ in range(self.num_steps):
            actions = alg.act(obs)
            obs, rewards, dones, extras = env.step(actions.to(env.device), live=live)
            obs, rewards, dones = obs.to(alg.device), rewards.to(alg.device), dones.to(alg.device)
            alg.process_env_step(obs, rewards, dones, extras)
            self.log.add_step()
        if self.returns:
            alg.compute_returns(obs)
        return obs

    def collect(self, obs):
        """One iteration's collection from `obs` (the environment's current observations); the last observations."""
        if not self.graph:
            return self.body(obs)
        if self._graph is not None:
            if obs is not self._obs_in:  # the captured graph reads the buffers it was captured on
                self._obs_in.update_(obs)
            self._graph.replay()
            self.alg.storage.step = self.num_steps  # as the body leaves it
            return self._obs_out
        device = torch.device(self.alg.device)
        if not self._warmed_up:  # warm-up: eager, on a side stream
            side = torch.cuda.Stream(device=device)
            side.wait_stream(torch.cuda.current_stream(device))
            with torch.cuda.stream(side), wp.ScopedStream(wp.stream_from_torch(side)):
                out = self.body(obs)
            torch.cuda.current_stream(device).wait_stream(side)
            self._warmed_up = True
            return out
        torch.cuda.synchronize(device)
        graph = torch.cuda.CUDAGraph()
        try:
            with torch.cuda.graph(graph), warp_joins_capture(device):
                out = self.body(obs, live=True)
        except RuntimeError as exc:
            raise RuntimeError(f"capturing the rollout as a CUDA graph failed ({exc}); train without it: "
                               "--set ppo.cuda_graph_rollout=false") from exc
        self._obs_in, self._obs_out, self._graph = obs, out, graph
        graph.replay()  # capturing records without running
        return out
