"""A policy flown in the differentiable model itself (issue 29): the other side of the gap between the model that APG
and SHAC train on (the analytic cue, its soft visibility, the smoothed reward terms) and the rasterised evaluation.

`model_evaluation` flies `episodes` fresh episodes of a checkpoint's actor for the episode's length, each from the
environment's reset draw, in windows of one step (of the cue's latency and camera period where those need more),
and sums each episode's reward while it flies: a crash ends its return as the environment's termination does (to
within a window, the step after where the window is longer than one).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from newton_servo.control.diff_rollout import RolloutConfig
from newton_servo.evaluation.jobs import agent_setup
from newton_servo.rl.diff_policy import PolicyRollout
from newton_servo.runio import load_checkpoint


def model_evaluation(checkpoint, episodes: int = 100, seed: int = 1000, device: str = "cpu") -> dict:
    """{'reward': mean return, 'survival': share that flew the whole episode} of `checkpoint` in the differentiable
    model under the run's own realism."""
    setup = agent_setup(str(checkpoint), device)
    saved = load_checkpoint(checkpoint)
    train, state = saved["infos"]["newton_servo"]["train"], saved["actor_state_dict"]
    params = [state[k].numpy() for k in state if k.startswith("mlp.") and k.endswith((".weight", ".bias"))]
    timing = setup.env_cfg.timing
    horizon = max(1, timing.cue_latency_steps + timing.camera_period_steps - 1)
    env_cfg = dataclasses.replace(setup.env_cfg, task=setup.task)
    rollout = PolicyRollout(env_cfg, RolloutConfig(num_envs=episodes, horizon=horizon,
                                                         edge_softness_px=train["apg"]["edge_softness_px"]),
                            tuple(train["ppo"]["actor_hidden_dims"]), train["ppo"]["activation"])
    rollout.set_parameters(params)
    rollout.start(seed)
    returns, flying = np.zeros(episodes), np.ones(episodes, dtype=bool)
    for _ in range(setup.env_cfg.sim.max_episode_steps // horizon):
        rollout.forward()
        returns += flying * rollout.terms.numpy().sum(axis=1)
        flying &= rollout.flying()
        rollout.advance(resets=False)
    return {"reward": float(returns.mean()), "survival": float(flying.mean())}
