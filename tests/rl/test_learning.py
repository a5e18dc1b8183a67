"""A short real training run on the CPU learns: its policy beats a random and a hover-only policy."""

from __future__ import annotations

import pytest
import torch

from newton_servo.config import EnvConfig, apply_overrides
from newton_servo.evaluation.protocol import EvalConfig, evaluate_agent
from newton_servo.rl.train import train
from newton_servo.rl.train_config import TrainConfig


class Hover:
    def __init__(self, env):
        self.a = torch.zeros(env.num_envs, 4)
        self.a[:, 0] = env.hover_action

    def reset(self, done=None):
        pass

    def __call__(self, obs, obs_full):
        return self.a


class Random:
    def __init__(self, env):
        self.g = torch.Generator().manual_seed(0)
        self.n = env.num_envs

    def reset(self, done=None):
        pass

    def __call__(self, obs, obs_full):
        return torch.rand(self.n, 4, generator=self.g) * 2 - 1


@pytest.mark.slow
def test_short_training_beats_random_and_hover(tmp_path):
    from newton_servo.control.agents import PolicyAgent

    cfg = apply_overrides(TrainConfig(), {"env.num_envs": 512, "iterations": 120, "curriculum.kind": "direct",
                                          "save_interval": 120})
    train(cfg, tmp_path / "run", quiet=True, print_every=40)
    agent = PolicyAgent(tmp_path / "run" / "model_120.pt", "cpu")
    ecfg = EvalConfig(episodes=100, runs=1)
    env_cfg = EnvConfig()
    learned = evaluate_agent(lambda env: agent, env_cfg, ecfg, progress=False)["metrics"]
    hover = evaluate_agent(Hover, env_cfg, ecfg, progress=False)["metrics"]
    rand = evaluate_agent(Random, env_cfg, ecfg, progress=False)["metrics"]
    r, h, z = learned["reward"]["mean"], hover["reward"]["mean"], rand["reward"]["mean"]
    print(f"hard static reward: learned {r:.1f}, hover-only {h:.1f}, random {z:.1f}")
    assert h > z + 20.0  # hovering survives and often sees the target
    assert r > h + 15.0 and r > z + 40.0
    assert learned["success"]["mean"] > 5 * max(hover["success"]["mean"], 0.01)
