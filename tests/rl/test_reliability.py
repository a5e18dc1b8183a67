"""Reliability of training: crashes lose at most one save interval, a signal stops a run cleanly, one process
trains a run at a time, files are written atomically."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch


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


@pytest.mark.slow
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
    from newton_servo.rl.train import train
    from newton_servo.rl.train_config import TrainConfig
    from newton_servo.runio import RunError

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
