"""Reliability: non-finite state is contained, crashes lose at most one save interval, runs repeat exactly."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import torch

from conftest import make_env


def test_nan_in_one_env_is_reset_and_contained():
    env = make_env(8)
    ref = make_env(8)
    actions = torch.rand(8, 4) * 2 - 1
    for e in (env, ref):
        for _ in range(3):
            e.step(actions)
    q = env.states[0].body_q.numpy()
    b = 3 * env.servo.bodies_per_world + env.servo.drone_body
    q[b, 0] = np.nan
    q[b, 4] = np.inf
    env.states[0].body_q.assign(q)
    obs, rew, done, extras = env.step(actions)
    _, rew_ref, done_ref, _ = ref.step(actions)
    assert torch.isfinite(obs["policy"]).all() and torch.isfinite(obs["critic"]).all() and torch.isfinite(rew).all()
    assert done[3] == 1.0 and extras["time_outs"][3] == 0.0 and rew[3] == 0.0
    others = [i for i in range(8) if i != 3]
    torch.testing.assert_close(rew[others], rew_ref[others], rtol=0, atol=0)
    assert env.ep_last.numpy()[3, 12] == 1.0  # the episode record says why it ended
    assert float(extras["log"]["Episode_Termination/diverged"]) > 0.0
    assert np.isfinite(env.states[0].body_q.numpy()).all()  # the reset put a finite state back
    for _ in range(5):
        obs, rew, done, extras = env.step(actions)
        assert torch.isfinite(obs["policy"]).all() and torch.isfinite(rew).all()


def test_blown_up_state_counts_as_diverged():
    env = make_env(3)
    qd = env.states[0].body_qd.numpy()
    qd[1 * env.servo.bodies_per_world + env.servo.drone_body, 3:] = [3.0e3, -2.0e3, 0.0]  # rad/s: far past any flight
    env.states[0].body_qd.assign(qd)
    _, rew, done, extras = env.step(torch.zeros(3, 4))
    assert done[1] == 1.0 and rew[1] == 0.0 and extras["time_outs"][1] == 0.0
    assert env.ep_last.numpy()[1, 12] == 1.0
    assert done[0] == 0.0 and done[2] == 0.0


def test_nonfinite_actions_are_ignored():
    env = make_env(2)
    a = torch.tensor([[float("nan"), float("inf"), -float("inf"), 0.0], [0.0, 0.0, 0.0, 0.0]])
    obs, rew, done, _ = env.step(a)
    assert torch.isfinite(obs["policy"]).all() and torch.isfinite(rew).all()
    assert np.isfinite(env.smoothed.numpy()).all()


def test_cpu_evaluation_is_deterministic():
    from newton_servo.agents import make_classical
    from newton_servo.config import EnvConfig
    from newton_servo.evaluate import EvalConfig, evaluate_agent

    cfg = EnvConfig()
    ecfg = EvalConfig(episodes=20, runs=2, seed=5)
    a = evaluate_agent(lambda env: make_classical("classical3d", env), cfg, ecfg, progress=False)["metrics"]
    b = evaluate_agent(lambda env: make_classical("classical3d", env), cfg, ecfg, progress=False)["metrics"]
    assert a == b


def test_sigkill_mid_training_then_resume(tmp_path, repo_root):
    run = tmp_path / "run"
    cmd = [sys.executable, "scripts/train.py", "--num-envs", "32", "--iterations", "40", "--save-interval", "5",
           "--run-dir", str(run), "--eval-episodes", "0", "--print-every", "1", "--set", "ppo.num_steps_per_env=8"]
    proc = subprocess.Popen(cmd, cwd=repo_root, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    saw = 0
    deadline = time.time() + 300
    for line in proc.stdout:  # wait until a few checkpoints exist, then kill without warning
        if line.startswith("it "):
            saw = int(line.split()[1].split("/")[0])
        if saw >= 12 or time.time() > deadline:
            break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert saw >= 12
    done_before = max(int(p.stem.split("_")[1]) for p in run.glob("model_*.pt"))
    assert done_before >= saw - 5  # at most one save interval lost
    # a torn write of a newer checkpoint is skipped on resume
    (run / f"model_{done_before + 5}.pt").write_bytes(b"\x80\x02truncated")
    r = subprocess.run([sys.executable, "scripts/train.py", "--run-dir", str(run), "--resume", "--eval-episodes", "0",
                        "--print-every", "1"], cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"iteration {done_before}" in r.stdout and "skipping" in r.stdout
    first = [ln for ln in r.stdout.splitlines() if ln.startswith("it ")][0]
    assert first.split()[1] == f"{done_before + 1}/40"
    assert (run / "model_40.pt").is_file() and (run / "policy.onnx").is_file()
    curves = (run / "curves.csv").read_text().splitlines()
    assert len(curves) == 41  # header + one row per iteration, none twice
    assert json.loads((run / "config.json").read_text())["train"]["iterations"] == 40


def test_sigterm_stops_training_then_resume_on_another_device(tmp_path, repo_root):
    """SIGTERM: the run saves, exports no policy and exits 75; --resume --device goes on elsewhere to the end."""
    run = tmp_path / "run"
    cmd = [sys.executable, "scripts/train.py", "--num-envs", "16", "--iterations", "200", "--save-interval", "50",
           "--run-dir", str(run), "--eval-episodes", "0", "--print-every", "1", "--set", "ppo.num_steps_per_env=4",
           "--device", "cpu"]
    proc = subprocess.Popen(cmd, cwd=repo_root, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    for line in proc.stdout:
        if line.startswith("it ") and int(line.split()[1].split("/")[0]) >= 3:
            break
    proc.send_signal(signal.SIGTERM)
    rest = proc.stdout.read()
    assert proc.wait(timeout=120) == 75, rest
    assert "stopped at iteration" in rest and "no policy exported" in rest
    saved = max(int(p.stem.split("_")[1]) for p in run.glob("model_*.pt"))
    assert 3 <= saved < 200 and not (run / "policy.onnx").exists()
    config = json.loads((run / "config.json").read_text())
    config["train"]["env"]["device"] = "cuda:7"  # as if trained on a GPU this machine lacks
    (run / "config.json").write_text(json.dumps(config))
    resume = [sys.executable, "scripts/train.py", "--run-dir", str(run), "--resume", "--eval-episodes", "0"]
    if not torch.cuda.is_available():
        r = subprocess.run(resume, cwd=repo_root, capture_output=True, text=True, timeout=300)
        assert r.returncode == 2 and "trained on cuda:7: pass --device cpu" in r.stderr, r.stderr
    r = subprocess.run([sys.executable, "scripts/train.py", "--run-dir", str(run), "--resume", "--device", "cpu",
                        "--eval-episodes", "0", "--print-every", "50"], cwd=repo_root, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"iteration {saved}" in r.stdout and (run / "model_200.pt").is_file() and (run / "policy.onnx").is_file()


def test_a_run_is_trained_by_one_process_at_a_time(tmp_path):
    import socket

    import pytest

    from newton_servo.config import apply_overrides
    from newton_servo.runio import RunError
    from newton_servo.train import TrainConfig, train

    cfg = apply_overrides(TrainConfig(), {"env.num_envs": 16, "iterations": 1, "ppo.num_steps_per_env": 8})
    run = tmp_path / "run"
    run.mkdir()
    (run / ".lock").write_text(f"{socket.gethostname()} {os.getpid()}")  # a live process holds it
    with pytest.raises(RunError, match=f"being trained by process {os.getpid()}"):
        train(cfg, run, quiet=True)
    assert not (run / "config.json").exists()
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    (run / ".lock").write_text(f"{socket.gethostname()} {gone.pid}")  # its process has exited: taken over
    train(cfg, run, quiet=True)
    assert (run / "policy.onnx").is_file() and not (run / ".lock").exists()


def test_atomic_writes_keep_the_file_mode(tmp_path):
    from newton_servo.runio import atomic_write_text

    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "new.txt", "a")
        assert (tmp_path / "new.txt").stat().st_mode & 0o777 == 0o644  # as open() would make it, not mkstemp's 0600
        os.chmod(tmp_path / "new.txt", 0o640)
        atomic_write_text(tmp_path / "new.txt", "b")
        assert (tmp_path / "new.txt").stat().st_mode & 0o777 == 0o640 and (tmp_path / "new.txt").read_text() == "b"
    finally:
        os.umask(old)
