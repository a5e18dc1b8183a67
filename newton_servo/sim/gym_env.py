"""Gymnasium front ends of the servo environment, for other RL libraries (skrl, Stable-Baselines3, cleanrl).

- `ServoVectorEnv`: a `gymnasium.vector.VectorEnv` over all environments (numpy in and out), with
  same-step auto-reset: the last observation of a finished episode is in `infos["final_obs"]`
  (mask `infos["_final_obs"]`), so truncated episodes can be bootstrapped.
- `ServoGymEnv`: one environment as a `gymnasium.Env` (reset / step / terminated / truncated).
- Registered with Gymnasium as `NewtonServo-v0` when `newton_servo` is imported: `gymnasium.make("NewtonServo-v0",
  obs=..., realism=..., scene=..., device=..., config={...})` is a `ServoGymEnv`, and `gymnasium.make_vec(
  "NewtonServo-v0", num_envs=N, vectorization_mode="vector_entry_point", ...)` a `ServoVectorEnv` (`env_config`
  says what the keywords are).
Observations are the policy group of the chosen variant (12, 11, 3 or 9 numbers); actions are the 4D
normalised command in [-1, 1].
"""

from __future__ import annotations

import dataclasses
import pathlib

import gymnasium as gym
import numpy as np
import torch
import warp as wp
from gymnasium.vector import AutoresetMode, VectorEnv

from newton_servo.config import ConfigError, EnvConfig, SceneConfig, apply_overrides, to_dict
from newton_servo.config.presets import with_realism
from newton_servo.sim.env import ServoEnv

ENV_ID = "NewtonServo-v0"


def env_config(obs: str = "full", realism: str = "ideal", scene: str | None = None, device: str = "cpu",
               config: dict | None = None, num_envs: int = 1, render_mode: str | None = None) -> EnvConfig:
    """The EnvConfig of `gymnasium.make`'s keywords: the observation variant, the flight-realism preset, a scene file
    (default: the preset's, else the default scene), the device, and any other EnvConfig fields as `config`
    ({"perception.blob": "nearest", "sim.solver": "xpbd"}, dotted or nested); ConfigError names a bad one."""
    if render_mode is not None:
        raise ConfigError(f"{ENV_ID} renders nothing itself (render_mode {render_mode!r}); record episodes with "
                          "evaluate.py --rerun")
    cfg = with_realism(EnvConfig(), realism)
    cfg = apply_overrides(cfg, {"obs": obs, "device": device, "num_envs": int(num_envs), **(config or {})})
    if scene is not None:
        path = str(pathlib.Path(scene).expanduser().resolve())  # of the caller's folder, as on the command line
        cfg = apply_overrides(cfg, {f"scene.{k}": v for k, v in to_dict(SceneConfig(usd_path=path)).items()})
    return cfg


def make_env(**kwargs) -> ServoGymEnv:
    """`gymnasium.make("NewtonServo-v0", **kwargs)`: one environment (`env_config`'s keywords)."""
    return ServoGymEnv(env_config(**kwargs))


def make_vector_env(num_envs: int = 1, **kwargs) -> ServoVectorEnv:
    """`gymnasium.make_vec("NewtonServo-v0", num_envs, vectorization_mode="vector_entry_point", **kwargs)`."""
    return ServoVectorEnv(env_config(num_envs=num_envs, **kwargs))


def env_spaces(env: ServoEnv) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    """(observation space, action space) of one environment of `env`: the policy group, and the 4D command."""
    obs = gym.spaces.Box(-np.inf, np.inf, shape=(env.num_obs,), dtype=np.float32)
    act = gym.spaces.Box(-1.0, 1.0, shape=(env.num_actions,), dtype=np.float32)
    return obs, act


class ServoVectorEnv(VectorEnv):
    """All `cfg.num_envs` environments as one Gymnasium vector environment."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, cfg: EnvConfig):
        self.env = ServoEnv(cfg, keep_final_obs=True)
        self.num_envs = cfg.num_envs
        self.device = cfg.device  # where the environment steps (skrl puts its models there)
        self.single_observation_space, self.single_action_space = env_spaces(self.env)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        td = self.env.reset(seed=seed)
        return td["policy"].cpu().numpy().copy(), {}

    def step(self, actions):
        a = torch.as_tensor(np.asarray(actions, dtype=np.float32), device=self.env.device)
        td, rew, done, extras = self.env.step(a)
        time_out = extras["time_outs"].cpu().numpy() > 0.5
        finished = done.cpu().numpy() > 0.5
        infos = {}
        if finished.any():
            infos["final_obs"] = wp.to_torch(self.env.obs_final[1]).cpu().numpy().copy()
            infos["_final_obs"] = finished
        return (td["policy"].cpu().numpy().copy(), rew.cpu().numpy().copy(), finished & ~time_out, time_out, infos)


class ServoGymEnv(gym.Env):
    """One servo environment as a `gymnasium.Env`."""

    metadata = {"render_modes": []}

    def __init__(self, cfg: EnvConfig | None = None):
        cfg = dataclasses.replace(cfg or EnvConfig(), num_envs=1)
        self.env = ServoEnv(cfg, keep_final_obs=True)
        self.observation_space, self.action_space = env_spaces(self.env)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(0, 2**31 - 1))
        td = self.env.reset(seed=seed)
        return td["policy"][0].cpu().numpy().copy(), {}

    def step(self, action):
        a = torch.as_tensor(np.asarray(action, dtype=np.float32).reshape(1, self.env.num_actions), device=self.env.device)
        td, rew, done, extras = self.env.step(a)
        finished = bool(done[0] > 0.5)
        truncated = bool(extras["time_outs"][0] > 0.5)
        obs = wp.to_torch(self.env.obs_final[1])[0] if finished else td["policy"][0]
        return obs.cpu().numpy().copy(), float(rew[0]), finished and not truncated, truncated, {}
