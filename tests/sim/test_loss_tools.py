"""The tools around target loss (issue 27): edit_scene.py's moving distractors and clutter, evaluate.py's occlusion,
jump and search options, the classical search, and a recurrent policy evaluated with its hidden state reset."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import torch

from newton_servo.control.controllers import ClassicalServo, SearchConfig, ServoGains
from newton_servo.sim.scene_edit import scene_parameters


def _cli(repo_root, script, *args):
    return subprocess.run([sys.executable, f"scripts/{script}", *args], capture_output=True, text=True, cwd=repo_root,
                          timeout=600)


def test_edit_scene_adds_a_moving_decoy_and_clutter(tmp_path, repo_root):
    scene = str(tmp_path / "s.usda")
    assert _cli(repo_root, "edit_scene.py", "create", scene).returncode == 0
    r = _cli(repo_root, "edit_scene.py", "add-distractor", scene, "--name", "decoy", "--shape", "sphere", "--color",
             "target", "--position", "3.6,-0.8,1.5", "--motion", "lateral", "--freq", "0.2", "--amplitude", "0.8")
    assert r.returncode == 0, r.stderr
    assert _cli(repo_root, "edit_scene.py", "clutter", scene, "--count", "5", "--seed", "2").returncode == 0
    again = _cli(repo_root, "edit_scene.py", "clutter", scene, "--count", "3", "--seed", "3")
    assert again.returncode == 0, again.stderr  # a second batch takes its own names
    d = scene_parameters(scene)["distractors"]
    assert len(d) == 9
    decoy = next(x for x in d if x["name"] == "decoy")
    assert decoy["motion"] == "lateral" and decoy["amplitude_m"] == 0.8 and decoy["color"] == [1.0, 0.0, 0.0]
    bad = _cli(repo_root, "edit_scene.py", "add-distractor", scene, "--name", "x", "--motion", "spin")
    assert bad.returncode != 0 and len(bad.stderr.strip().splitlines()) == 1


def test_evaluate_cli_occlusion_reports_reacquisition(tmp_path, repo_root):
    out = tmp_path / "occ.json"
    r = _cli(repo_root, "evaluate.py", "--policy", "classical3d", "--search", "--perturb", "occlusion", "--duration",
             "0.5", "--episodes", "8", "--runs", "1", "--json", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert data["config"]["eval"]["conditions"]["occlusion_s"] == 0.5
    assert data["metrics"]["losses"]["mean"] >= 1 and 0.0 <= data["metrics"]["reacquire_rate"]["mean"] <= 1.0
    assert data["config"]["agent"] == "classical3d+search"
    bad = _cli(repo_root, "evaluate.py", "--policy", "classical3d", "--perturb", "occlusion", "--duration", "0")
    assert bad.returncode != 0 and "--duration" in bad.stderr


def test_the_classical_search_yaws_towards_where_the_target_left_then_sweeps_back():
    sc = SearchConfig(rate_rad_s=2.0, grace_s=0.1, sweep_rad=0.4)
    ctrl = ClassicalServo(ServoGains(), depth=True, num_envs=2, thrust_to_weight=1.9, desired_depth_norm=0.4,
                          policy_dt_s=0.02, search=sc)
    plain = ClassicalServo(ServoGains(), depth=True, num_envs=2, thrust_to_weight=1.9, desired_depth_norm=0.4,
                           policy_dt_s=0.02)
    obs = torch.zeros(2, 12)
    obs[:, 6:9] = torch.tensor([0.0, 0.0, -1.0])
    obs[:, 9] = torch.tensor([0.8, -0.8])  # seen at the right edge, at the left edge
    obs[:, 11] = 0.4
    ctrl(obs)
    lost = obs.clone()
    lost[:, 9:12] = 0.0
    yaw = np.array([ctrl(lost)[:, 3].numpy() for _ in range(40)])
    assert (yaw[:4] == 0).all()  # the grace time
    assert yaw[6, 0] < 0 < yaw[6, 1]  # right: a negative yaw moment; left: positive
    assert yaw[20, 0] > 0 > yaw[20, 1]  # the sweep turns back after sweep_rad / rate = 0.2 s
    assert (plain(lost)[:, 3] == 0).all()  # without a search nothing yaws


def test_a_recurrent_policy_trains_and_evaluates_with_its_memory_reset(tmp_path):
    from newton_servo.config import apply_overrides
    from newton_servo.control.agents import PolicyAgent
    from newton_servo.rl.train import train
    from newton_servo.rl.train_config import TrainConfig
    from newton_servo.sim.env import ServoEnv

    cfg = apply_overrides(TrainConfig(), {"env.num_envs": 16, "env.obs": "memory", "iterations": 2,
                                          "ppo.num_steps_per_env": 8, "ppo.rnn_type": "gru", "ppo.rnn_hidden_dim": 16,
                                          "env.conditions.motion": "jump", "env.conditions.occlusion_s": 0.5})
    train(cfg, tmp_path / "run", quiet=True)
    agent = PolicyAgent(tmp_path / "run" / "model_2.pt", "cpu")
    assert agent.recurrent and agent.num_obs == 17
    env = ServoEnv(apply_overrides(cfg.env, {"num_envs": 4}))
    obs = env.reset(seed=0)
    first = agent(obs, env.obs_full_t).clone()
    for _ in range(5):
        agent(obs, env.obs_full_t)
    assert not torch.allclose(agent(obs, env.obs_full_t), first)  # the same input, another memory
    agent.reset(torch.tensor([1.0, 0.0, 0.0, 0.0]))
    again = agent(obs, env.obs_full_t)
    torch.testing.assert_close(again[0], first[0])  # a reset environment starts from an empty memory
    assert (tmp_path / "run" / "policy.onnx").is_file()
