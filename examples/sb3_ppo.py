"""Stable-Baselines3 PPO on all the servo environments at once, then newton-servo's evaluation protocol.

    pip install -e ".[sb3]"
    python examples/sb3_ppo.py --num-envs 1024 --steps 4000000

`ServoSB3VecEnv` is SB3's own `VecEnv` over the whole batch (numpy in and out, SB3's auto-reset contract), so
`PPO("MlpPolicy", env)` steps 1,024 environments per call instead of one. The settings follow newton-servo's PPO
(SPEC 5) where SB3 has them: 24 steps per environment per update, 5 epochs of 4 minibatches, actor and critic
(64, 64) with ELU, learning rate 5e-4, clip 0.2, entropy 0.005, gradient norm 1.0. SB3 trains on the final task
from the start (a Direct curriculum); the policy is then evaluated on the hard static setting, as every study
evaluates its policies.
"""

from __future__ import annotations

import time

import stable_baselines3
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecMonitor

from newton_servo.config import EnvConfig
from newton_servo.config.presets import with_realism
from newton_servo.evaluation.external import evaluate_and_report, example_arguments
from newton_servo.sim.sb3_vec_env import ServoSB3VecEnv


def main() -> None:
    args = example_arguments(__doc__.splitlines()[0])
    cfg = with_realism(EnvConfig(obs=args.obs, num_envs=args.num_envs, seed=args.seed), args.realism)
    env = VecMonitor(ServoSB3VecEnv(cfg))
    n_steps = 24
    model = PPO("MlpPolicy", env, n_steps=n_steps, batch_size=args.num_envs * n_steps // 4, n_epochs=5,
                learning_rate=5e-4, gamma=0.99, gae_lambda=0.95, clip_range=0.2, ent_coef=0.005, vf_coef=1.0,
                max_grad_norm=1.0, target_kl=None, seed=args.seed, device="cpu", verbose=0,
                tensorboard_log=None, policy_kwargs={"net_arch": {"pi": [64, 64], "vf": [64, 64]},
                                                    "activation_fn": torch.nn.ELU})
    t0 = time.time()
    model.learn(total_timesteps=args.steps)
    wall = time.time() - t0
    evaluate_and_report(lambda obs: model.predict(obs, deterministic=True)[0], args, "stable-baselines3",
                        stable_baselines3.__version__, model.num_timesteps, wall)


if __name__ == "__main__":
    main()
