"""The Gymnasium front ends: Gymnasium's own checker, vector shapes, same-step auto-reset with the final observation."""

from __future__ import annotations

import numpy as np


def test_gymnasium_wrappers_pass_the_checker():
    from gymnasium.utils.env_checker import check_env

    from newton_servo.config import EnvConfig
    from newton_servo.sim.gym_env import ServoGymEnv, ServoVectorEnv

    env = ServoGymEnv(EnvConfig(obs="no_depth"))
    check_env(env, skip_render_check=True)
    vec = ServoVectorEnv(EnvConfig(num_envs=5))
    obs, _ = vec.reset(seed=3)
    assert obs.shape == (5, 12) and vec.action_space.shape == (5, 4)
    for _ in range(30):
        obs, rew, term, trunc, info = vec.step(np.full((5, 4), [-1.0, 0.0, 0.0, 0.0], dtype=np.float32))
        assert obs.shape == (5, 12) and rew.shape == (5,)
        if term.any():
            assert info["_final_obs"][term].all()
            break
    assert term.any()  # zero thrust: the drones fall through the floor within 30 steps
