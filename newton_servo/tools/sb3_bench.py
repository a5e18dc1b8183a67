"""Stable-Baselines3 PPO's training env-steps/s on the one-environment wrapper against the vector adapter (issue 32):
`scripts/bench.py --sb3`.

Two rows, each whole `PPO.learn` calls (collection and update) after one warm-up update, on the CPU:

- `one-env wrapper`: `PPO("MlpPolicy", DummyVecEnv([ServoGymEnv]))` with SB3's default PPO (2,048 steps per update,
  10 epochs of 64-sample minibatches), as a new user gets it;
- `vector adapter`: `ServoSB3VecEnv` at `num_envs` environments with examples/sb3_ppo.py's settings (newton-servo's
  PPO: 24 steps per environment per update, 5 epochs of 4 minibatches, (64, 64) ELU networks).

Imports Stable-Baselines3 (the `sb3` extra).
"""

from __future__ import annotations

import dataclasses
import time

import torch

from newton_servo.config import EnvConfig

EXAMPLE_PPO = {"n_steps": 24, "n_epochs": 5, "learning_rate": 5e-4, "gamma": 0.99, "gae_lambda": 0.95,
               "clip_range": 0.2, "ent_coef": 0.005, "vf_coef": 1.0, "max_grad_norm": 1.0}
"""examples/sb3_ppo.py's PPO settings (its batch size is a quarter of an update's samples)."""


def _learn_rate(model, updates: int) -> tuple[float, int]:
    """(env-steps/s, env-steps) of `updates` whole PPO updates after one warm-up update."""
    per_update = model.n_steps * model.env.num_envs
    model.learn(total_timesteps=per_update)
    t0 = time.perf_counter()
    model.learn(total_timesteps=updates * per_update, reset_num_timesteps=False)
    return updates * per_update / (time.perf_counter() - t0), updates * per_update


def run_sb3_bench(num_envs: int = 1024, updates: int = 3, progress=print) -> list[dict]:
    from stable_baselines3 import PPO  # noqa: PLC0415 (the sb3 extra)
    from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: PLC0415

    from newton_servo.sim.gym_env import ServoGymEnv  # noqa: PLC0415
    from newton_servo.sim.sb3_vec_env import ServoSB3VecEnv  # noqa: PLC0415

    rows = []
    one = PPO("MlpPolicy", DummyVecEnv([ServoGymEnv]), seed=0, device="cpu")
    rate, steps = _learn_rate(one, 1)
    rows.append({"what": "one-env wrapper (DummyVecEnv of ServoGymEnv), SB3's default PPO", "num_envs": 1,
                 "env_steps": steps, "env_steps_per_s": rate})
    progress(f"[newton-servo] SB3 one-env wrapper: {rate:,.0f} env-steps/s")
    env = ServoSB3VecEnv(dataclasses.replace(EnvConfig(), num_envs=num_envs))
    vec = PPO("MlpPolicy", env, batch_size=num_envs * EXAMPLE_PPO["n_steps"] // 4, seed=0, device="cpu",
              policy_kwargs={"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "activation_fn": torch.nn.ELU},
              **EXAMPLE_PPO)
    rate, steps = _learn_rate(vec, updates)
    rows.append({"what": "vector adapter (ServoSB3VecEnv), examples/sb3_ppo.py's PPO", "num_envs": num_envs,
                 "env_steps": steps, "env_steps_per_s": rate})
    progress(f"[newton-servo] SB3 vector adapter at {num_envs:,} envs: {rate:,.0f} env-steps/s")
    for r in rows:
        r["torch_threads"] = torch.get_num_threads()
    return rows


def format_sb3_rows(rows: list[dict], machine: str) -> str:
    base = rows[0]["env_steps_per_s"]
    out = [f"Stable-Baselines3 PPO training on {machine}", "", "| environment | envs | env-steps/s | x one-env |",
           "|---|---|---|---|"]
    out += [f"| {r['what']} | {r['num_envs']:,} | {r['env_steps_per_s']:,.0f} | {r['env_steps_per_s'] / base:.1f} |"
            for r in rows]
    return "\n".join(out)
