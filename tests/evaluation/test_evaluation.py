"""Metrics, perturbations, target motion, determinism and the evaluation entry point (SPEC 4, 7)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from conftest import make_env
from newton_servo.evaluation.protocol import METRICS, run_metrics
from newton_servo.kernels.records import EPISODE_FIELDS, FIELD

SUMS = [FIELD[k] for k in ("reward", "length", "visible_steps", "center_error_sum", "depth_error_sum", "success_steps",
                           "time_out")]
"""The record fields a hand-made episode fills, in this order."""

def test_metrics_on_a_hand_made_trajectory():
    rec = np.zeros((2, EPISODE_FIELDS))
    # episode 0: 500 steps, 400 visible with centre errors summing to 8 and depth errors to 120, 300 successes
    rec[0, SUMS] = [90.0, 500, 400, 8.0, 120.0, 300, 1]
    # episode 1: died after 100 steps, 50 visible, errors 5 and 30, 10 successes
    rec[1, SUMS] = [10.0, 100, 50, 5.0, 30.0, 10, 0]
    m = run_metrics(rec)
    assert m["reward"] == 50.0 and m["episode_length"] == 300.0
    assert m["center_error"] == pytest.approx(13.0 / 450) and m["depth_error"] == pytest.approx(150.0 / 450)
    assert m["visibility"] == pytest.approx(450 / 600) and m["success"] == pytest.approx(310 / 600)
    assert m["survival"] == 0.5


def test_a_run_with_no_visible_step_is_left_out_of_its_mean_and_the_table_says_so():
    from newton_servo.evaluation.protocol import summarise
    from newton_servo.evaluation.tables import format_table

    blind = np.zeros((1, EPISODE_FIELDS))
    blind[0, [FIELD["reward"], FIELD["length"], FIELD["time_out"]]] = [1.0, 500, 1]  # never saw the target: no centre or depth error is defined
    seen = np.zeros((1, EPISODE_FIELDS))
    seen[0, SUMS[:5] + SUMS[6:]] = [90.0, 500, 500, 10.0, 50.0, 1]
    stats = summarise([run_metrics(seen), run_metrics(blind), run_metrics(seen)])
    assert stats["center_error"]["mean"] == pytest.approx(0.02) and math.isnan(stats["center_error"]["runs"][1])
    row = format_table({"x": {"metrics": stats}}, metrics=("reward", "center_error")).splitlines()[2]
    assert row == "| x | 60.33 +- 51.38 | 0.0200 +- 0.0000 (2 of 3 runs) |"


def test_perturbation_statistics():
    n = 4000
    env = make_env(n, **{"conditions.cue_noise_std": 0.2})
    env.place(np.tile([0.0, 0.0, 1.5], (n, 1)), np.tile([2.06, 0.0, 1.5], (n, 1)))
    clean = env.perception.cue.numpy()[:, :3]
    noise = env.obs_full.numpy()[:, 9:12] - clean
    assert noise.std() == pytest.approx(0.2, rel=0.03) and abs(noise.mean()) < 0.01
    env.set_conditions(env.conditions.__class__(cue_dropout_prob=0.2))
    env.place(np.tile([0.0, 0.0, 1.5], (n, 1)), np.tile([2.06, 0.0, 1.5], (n, 1)))  # observed again
    dropped = (env.obs_full.numpy()[:, 9:12] == 0.0).all(axis=1)
    assert dropped.mean() == pytest.approx(0.2, abs=0.02)
    env.set_conditions(env.conditions.__class__(action_noise_std=0.2))
    env = make_env(n, **{"conditions.action_noise_std": 0.2, "task.smoothing_alpha": 0.0})
    env.step(torch.zeros(n, 4))
    applied = env.smoothed.numpy()  # alpha = 0: the clipped, noisy action itself
    assert applied.std() == pytest.approx(0.2, rel=0.03) and abs(applied.mean()) < 0.01


@pytest.mark.parametrize("motion", ["lateral", "helix"])
def test_target_motion_paths(motion):
    env = make_env(2, **{"conditions.motion": motion, "sim.episode_length_s": 20.0})
    anchor = env.target_anchor_w.numpy().copy()
    hover = torch.zeros(2, 4)
    hover[:, 0] = env.hover_action
    w = 2 * math.pi * 0.25
    for k in range(1, 101):
        env.step(hover)
        t = k * env.cfg.sim.policy_dt_s
        q = env.states[0].body_q.numpy()[env.servo.target_body :: env.servo.bodies_per_world, :3]
        if motion == "lateral":
            want = anchor + [0.0, 0.60 * math.sin(w * t), 0.0]
        else:
            want = anchor + [0.45 * (1 - math.cos(w * t)), 0.60 * math.sin(w * t), 0.35 * math.sin(w * t / 2)]
        np.testing.assert_allclose(q, want, atol=1e-5)


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "scripts/evaluate.py", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=600)


def test_evaluate_cli_json_has_every_key(tmp_path, repo_root):
    out = tmp_path / "res.json"
    r = run_cli("--policy", "classical3d", "--episodes", "6", "--runs", "2", "--json", str(out), "--quiet",
                cwd=repo_root)
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert set(data["metrics"]) >= set(METRICS)
    for key in METRICS:
        assert set(data["metrics"][key]) >= {"mean", "std"}
    assert "config" in data and data["config"]["eval"]["episodes"] == 6
    assert "centre error" in r.stdout  # the table
    from newton_servo.config import to_dict
    from newton_servo.control.agents import load_gains

    assert data["config"]["gains"] == to_dict(load_gains("classical3d"))  # the gains the numbers came from


def test_a_policy_is_evaluated_on_the_final_task_it_was_trained_to(tmp_path, repo_root):
    from newton_servo.config import apply_overrides
    from newton_servo.rl.train import train
    from newton_servo.rl.train_config import TrainConfig

    cfg = apply_overrides(TrainConfig(), {"env.num_envs": 16, "iterations": 1, "ppo.num_steps_per_env": 8,
                                          "curriculum.final.target_max_depth_m": 3.0})
    train(cfg, tmp_path / "run", quiet=True)
    out = tmp_path / "res.json"
    r = run_cli("--policy", str(tmp_path / "run"), "--episodes", "4", "--runs", "1", "--json", str(out), "--quiet",
                cwd=repo_root)
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert data["config"]["eval"]["task"]["target_max_depth_m"] == 3.0
    assert data["config"]["env"]["task"]["target_max_depth_m"] == 3.0 and "final task" in r.stdout


def test_same_seed_same_numbers(tmp_path, repo_root):
    outs = []
    for i in range(2):
        out = tmp_path / f"r{i}.json"
        r = run_cli("--policy", "classical2d", "--episodes", "5", "--runs", "1", "--seed", "7", "--json", str(out),
                    "--quiet", "--perturb", "visual", cwd=repo_root)
        assert r.returncode == 0, r.stderr
        outs.append(json.loads(out.read_text())["metrics"])
    assert outs[0] == outs[1]


def test_checkpoint_with_wrong_observation_size_is_refused(tmp_path, repo_root):
    from newton_servo.config import apply_overrides
    from newton_servo.rl.train import train
    from newton_servo.rl.train_config import TrainConfig

    cfg = apply_overrides(TrainConfig(), {"env.num_envs": 8, "iterations": 1, "ppo.num_steps_per_env": 4,
                                          "env.obs": "no_depth"})
    train(cfg, tmp_path / "run", quiet=True)
    r = run_cli("--policy", str(tmp_path / "run" / "model_1.pt"), "--obs", "full", "--episodes", "2", "--runs", "1",
                cwd=repo_root)
    assert r.returncode == 2
    assert "11D" in r.stderr and "12D" in r.stderr and "Traceback" not in r.stderr


def test_missing_tuned_gains_fall_back_aloud(tmp_path, monkeypatch, capsys):
    from newton_servo.control import agents
    from newton_servo.control.controllers import ServoGains

    monkeypatch.setattr(agents, "DEFAULT_GAINS", tmp_path / "none.json")
    assert agents.load_gains("classical2d") == ServoGains()
    assert "no tuned gains for classical2d" in capsys.readouterr().err
    (tmp_path / "none.json").write_text('{"classical3d": {"gains": {}}}')
    agents.load_gains("classical2d")
    assert "holds none for it" in capsys.readouterr().err


def test_cpu_evaluation_is_deterministic():
    from newton_servo.control.agents import make_classical
    from newton_servo.config import EnvConfig
    from newton_servo.evaluation.protocol import EvalConfig, evaluate_agent

    cfg = EnvConfig()
    ecfg = EvalConfig(episodes=20, runs=2, seed=5)
    a = evaluate_agent(lambda env: make_classical("classical3d", env), cfg, ecfg, progress=False)["metrics"]
    b = evaluate_agent(lambda env: make_classical("classical3d", env), cfg, ecfg, progress=False)["metrics"]
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)  # NaN (no target loss) equals NaN here
