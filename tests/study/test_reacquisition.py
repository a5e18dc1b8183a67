"""The re-acquisition study (issue 27): the pixel policy's mask observation against the rendered frame, a CNN policy
trained, exported and evaluated, and the report's target counts from evaluation files."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from conftest import make_env
from newton_servo.kernels.cues import color_matches_target
from newton_servo.study.reacquisition import AGENTS, CONDITIONS, ReacquisitionConfig, agent_run, eval_path
from newton_servo.study.reacquisition_report import write_outputs


def test_the_mask_observation_is_the_segmented_whole_frame():
    env = make_env(4, "cpu", obs="mask")
    n = env.num_envs
    env.reset(seed=0)
    drone = np.tile([0.0, 0.0, 1.5], (n, 1))
    env.place(drone, drone + [[2.0, 0.3 * k - 0.4, 0.1 * k] for k in range(n)])
    obs = env.get_observations()
    assert obs["policy"].shape == (n, 9) and obs["image"].shape == (n, 1, 48, 64)
    image = obs["image"].numpy()[:, 0].copy()
    rgb, _ = env.render_frames()
    want = color_matches_target(rgb.astype(np.float64) / 255.0, np.array(env.servo.target_color), 20.0, 0.15)
    np.testing.assert_array_equal(image, want.astype(np.float32))
    assert (image.reshape(n, -1).sum(1) >= env.perception.pixel_count.numpy()).all()  # the whole frame, not an ROI
    assert len({tuple(np.argwhere(im).mean(0).round(1)) for im in image}) == n  # each world's own target


def test_a_cnn_policy_trains_exports_and_evaluates(tmp_path):
    import onnxruntime as ort

    from newton_servo.config import apply_overrides
    from newton_servo.control.agents import PolicyAgent
    from newton_servo.rl.train import train
    from newton_servo.rl.train_config import TrainConfig
    from newton_servo.sim.env import ServoEnv

    cfg = apply_overrides(TrainConfig(), {"env.num_envs": 8, "env.obs": "mask", "iterations": 1,
                                          "ppo.num_steps_per_env": 4})
    train(cfg, tmp_path / "run", quiet=True)
    agent = PolicyAgent(tmp_path / "run" / "model_1.pt", "cpu")
    env = ServoEnv(apply_overrides(cfg.env, {"num_envs": 3}))
    obs = env.reset(seed=1)
    actions = agent(obs, env.obs_full_t)
    session = ort.InferenceSession(str(tmp_path / "run" / "policy.onnx"))
    got = session.run(None, {"obs": obs["policy"].numpy(), "image": obs["image"].numpy()})[0]
    np.testing.assert_allclose(got, actions.numpy(), rtol=1e-5, atol=1e-5)
    assert not torch.allclose(agent(env.step(actions)[0], env.obs_full_t), actions)  # the image moves the action


def _fake_study(tmp_path, rates: dict) -> ReacquisitionConfig:
    cfg = ReacquisitionConfig(out=str(tmp_path / "study"), seeds=2)
    base = {k: {"mean": 0.5} for k in ("reward", "success", "survival", "lock", "reacquire_rate", "reacquire_time_s")}
    for agent in AGENTS:
        for seed in range(cfg.seeds):
            for cond in CONDITIONS:
                m = json.loads(json.dumps(base))
                m["reacquire_rate"]["mean"] = rates.get((agent.name, cond.name, seed), 0.5)
                m["lock"]["mean"] = rates.get((agent.name, cond.name, "lock"), 0.9)
                path = eval_path(cfg, agent.name, seed, cond.name)
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps({"metrics": m}))
            if agent.controller is None:
                run = agent_run(cfg, agent, seed)
                run.mkdir(parents=True, exist_ok=True)
                (run / "curves.csv").write_text("iteration,env_steps,collect_s,learn_s\n1,1000,1.0,1.0\n2,2000,1.0,1.0\n")
    (tmp_path / "study" / "study.json").write_text(json.dumps({"machine": "test machine"}))
    return cfg


def test_the_report_counts_the_targets_over_seeds(tmp_path):
    rates = {("memory", "occlusion1", 0): 0.95, ("memory", "jump", 0): 0.92, ("memory", "occlusion1", 1): 0.95,
             ("memory", "jump", 1): 0.6, ("visual12", "jump", 0): 0.5, ("visual12", "jump", 1): 0.5,
             ("memory", "decoy_nearest", "lock"): 0.97}
    cfg = _fake_study(tmp_path, rates)
    files = write_outputs(cfg)
    assert all(f.is_file() for f in files)
    report = (tmp_path / "study" / "REPORT.md").read_text()
    memory = next(line for line in report.splitlines() if line.startswith("- **Visual PPO memory"))
    assert "after a jump on 1 of 2 seeds" in memory  # seed 1's jump is below 0.9
    assert "by >= 20 points on 1 of 2" in memory and "(by +26.0 points" in memory
    assert "with `nearest` on 2 of 2" in memory
    assert "| 500 +- 0 |" in (tmp_path / "study" / "tables.md").read_text()  # 2,000 env-steps in 4 s


@pytest.mark.parametrize("bad", ["--seeds 0", "--budget -1"])
def test_the_study_cli_refuses_bad_input_in_one_line(bad, repo_root):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "scripts/reacquisition_study.py", *bad.split()], capture_output=True,
                       text=True, cwd=repo_root, timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
