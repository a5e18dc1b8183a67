"""A Stable-Baselines3 `VecEnv` over `ServoEnv`: every environment in one batch, numpy in and out.

Stable-Baselines3 takes its own `VecEnv`, not a `gymnasium.vector.VectorEnv`, so without this it trains on
`ServoGymEnv` one environment at a time. The contract it follows (SB3's `DummyVecEnv`'s):

- `step_wait()` returns (obs, rewards, dones, infos): `dones` where an episode ended at this step (terminated or
  timed out); the environment has already reset those (same-step auto-reset), so `obs` holds their new first
  observation, and `infos[i]["terminal_observation"]` the last one of the episode that ended;
- `infos[i]["TimeLimit.truncated"]` is True where it ended by the time limit (the environment's own
  `extras["time_outs"]`, which rsl-rl bootstraps from as well), so SB3 bootstraps from the terminal observation;
- `reset()` seeds the batch from `seed()` (the first seed given; the batch has one random stream).

Imports Stable-Baselines3 (the optional extra `sb3`); nothing else in the package imports this module.
"""

from __future__ import annotations

import numpy as np
import torch
import warp as wp
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from newton_servo.config import EnvConfig
from newton_servo.sim.env import ServoEnv
from newton_servo.sim.gym_env import env_spaces


class ServoSB3VecEnv(VecEnv):
    """All `cfg.num_envs` servo environments as one Stable-Baselines3 vector environment."""

    render_mode = None

    def __init__(self, cfg: EnvConfig):
        self.env = ServoEnv(cfg, keep_final_obs=True)
        obs_space, act_space = env_spaces(self.env)
        super().__init__(cfg.num_envs, obs_space, act_space)
        self._actions: torch.Tensor | None = None

    def reset(self) -> np.ndarray:
        seed = next((s for s in self._seeds if s is not None), None)
        td = self.env.reset(seed=seed)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return td["policy"].cpu().numpy().copy()

    def step_async(self, actions: np.ndarray) -> None:
        a = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, -1)
        self._actions = torch.as_tensor(a, device=self.env.device)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        td, rew, done, extras = self.env.step(self._actions)
        self._actions = None
        dones = done.cpu().numpy() > 0.5
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        ended = np.flatnonzero(dones)
        if ended.size:
            final = wp.to_torch(self.env.obs_final[1]).cpu().numpy()
            timed_out = extras["time_outs"].cpu().numpy() > 0.5
            for i in ended:
                infos[i]["terminal_observation"] = final[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(timed_out[i])
        return td["policy"].cpu().numpy().copy(), rew.cpu().numpy().copy(), dones, infos

    def close(self) -> None:
        pass

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    def get_attr(self, attr_name: str, indices=None) -> list:
        """An attribute of the batch (one environment object holds them all), once per index."""
        value = getattr(self, attr_name) if attr_name == "render_mode" else getattr(self.env, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        raise AttributeError(f"ServoSB3VecEnv: setting {attr_name!r} per environment is not supported (the batch is "
                             "one ServoEnv; change its EnvConfig instead)")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        raise AttributeError(f"ServoSB3VecEnv: no per-environment method {method_name!r} (the batch is one ServoEnv)")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> list:
        return [None for _ in range(self.num_envs)]
