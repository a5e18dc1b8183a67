"""The Stable-Baselines3 vector adapter's contract (shapes, same-step auto-reset, terminal observations, truncation
flags against the environment's own time-outs) and the Gymnasium registration's round trips."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch
import warp as wp

import newton_servo  # noqa: F401 (registers NewtonServo-v0)
from newton_servo.config import ConfigError, EnvConfig
from newton_servo.sim.env import ServoEnv
from newton_servo.sim.gym_env import ServoGymEnv, ServoVectorEnv

pytest.importorskip("stable_baselines3")
from newton_servo.sim.sb3_vec_env import ServoSB3VecEnv  # noqa: E402

SHORT = EnvConfig(num_envs=6, sim=dataclasses.replace(EnvConfig().sim, episode_length_s=0.4))
"""Episodes of 20 policy steps, so that the time limit comes within a test."""


def actions(k: int, n: int) -> np.ndarray:
    """Step k's actions: a fixed pseudo-random mix of hovering and falling, some crashing before the limit."""
    rng = np.random.default_rng(k)
    a = rng.uniform(-0.3, 0.3, (n, 4)).astype(np.float32)
    a[: n // 3, 0] = -1.0  # no thrust: these fall and terminate
    return a


def test_the_adapter_steps_the_environment_with_sb3s_auto_reset_contract():
    sb3 = ServoSB3VecEnv(SHORT)
    ref = ServoEnv(SHORT, keep_final_obs=True)  # the environment itself, on the same seed and actions
    sb3.seed(7)
    obs = sb3.reset()
    td = ref.reset(seed=7)
    assert obs.dtype == np.float32 and obs.shape == (6, 12)
    np.testing.assert_array_equal(obs, td["policy"].numpy())
    terminated = truncated = 0
    for k in range(45):
        a = actions(k, 6)
        sb3.step_async(a)
        obs, rew, dones, infos = sb3.step_wait()
        td, r, done, extras = ref.step(torch.as_tensor(a))
        assert obs.shape == (6, 12) and rew.shape == (6,) and dones.dtype == bool and len(infos) == 6
        np.testing.assert_array_equal(obs, td["policy"].numpy())  # after the auto-reset: the new episode's first
        np.testing.assert_array_equal(rew, r.numpy())
        np.testing.assert_array_equal(dones, done.numpy() > 0.5)
        final = wp.to_torch(ref.obs_final[1]).numpy()
        time_out = extras["time_outs"].numpy() > 0.5
        for i, info in enumerate(infos):
            assert ("terminal_observation" in info) == dones[i]
            if dones[i]:
                np.testing.assert_array_equal(info["terminal_observation"], final[i])
                assert not np.array_equal(info["terminal_observation"], obs[i])
                assert info["TimeLimit.truncated"] == time_out[i]
                truncated += time_out[i]
                terminated += not time_out[i]
    assert terminated > 0 and truncated > 0  # both ways an episode ends were met
    assert sb3.get_attr("num_envs") == [6] * 6 and sb3.env_is_wrapped(gym.Wrapper) == [False] * 6
    with pytest.raises(AttributeError):
        sb3.set_attr("num_envs", 3)


def test_sb3_ppo_trains_on_the_adapter():
    from stable_baselines3 import PPO  # noqa: PLC0415

    env = ServoSB3VecEnv(dataclasses.replace(SHORT, num_envs=16))
    model = PPO("MlpPolicy", env, n_steps=8, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=16 * 8 * 2)
    assert model.num_timesteps == 256
    action, _ = model.predict(env.reset(), deterministic=True)
    assert action.shape == (16, 4)


def test_make_and_make_vec_round_trip_the_config():
    env = gym.make("NewtonServo-v0", obs="no_depth", realism="crazyflie", config={"perception.blob": "nearest"})
    inner = env.unwrapped
    assert isinstance(inner, ServoGymEnv) and env.observation_space.shape == (11,)
    assert inner.env.cfg.obs == "no_depth" and inner.env.cfg.perception.blob == "nearest"
    assert inner.env.cfg.vehicle.actuator == "rotors"  # the preset
    obs, _ = env.reset(seed=1)
    assert obs.shape == (11,)
    vec = gym.make_vec("NewtonServo-v0", num_envs=5, vectorization_mode="vector_entry_point", device="cpu")
    assert isinstance(vec, ServoVectorEnv) and vec.num_envs == 5 and vec.observation_space.shape == (5, 12)
    obs, _ = vec.reset(seed=2)
    assert obs.shape == (5, 12)
    for bad in ({"obs": "bogus"}, {"realism": "nope"}, {"config": {"sim.nonsense": 1}}, {"render_mode": "human"}):
        with pytest.raises(ConfigError):
            gym.make("NewtonServo-v0", **bad)
