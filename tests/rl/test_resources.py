"""Resources are checked before they are taken: a run's memory is estimated from its size and refused with one line
where it will not fit, before any environment is built; the estimate is checked against a measured run."""

from __future__ import annotations

import subprocess
import sys

import pytest

from newton_servo.cli import run_main
from newton_servo.cli import train as train_cli
from newton_servo.config import ConfigError
from newton_servo.rl.resources import MemoryEstimate, check_memory, check_run_fits, estimate_memory
from newton_servo.rl.train_config import make_train_config


def test_the_estimate_grows_with_environments_images_and_rollout():
    small = estimate_memory(make_train_config("cpu", 100, 0), (64, 48), 17)
    big = estimate_memory(make_train_config("cpu", 200, 0), (64, 48), 17)
    assert big.host - small.host == 100 * small.per_env
    sharper = estimate_memory(make_train_config("cpu", 100, 0), (128, 96), 17)
    assert sharper.per_env - small.per_env == (128 * 96 - 64 * 48) * 8  # colour and depth, 4 bytes each
    longer = estimate_memory(make_train_config("cpu", 100, 0, overrides={"ppo.num_steps_per_env": 48}), (64, 48), 17)
    assert longer.per_env > small.per_env
    gpu = estimate_memory(make_train_config("cuda:0", 100, 0), (64, 48), 17)
    assert gpu.device > 0 and gpu.host < gpu.device + small.host


def test_a_run_that_does_not_fit_is_refused_and_one_that_fits_is_not():
    est = MemoryEstimate(num_envs=1000, per_env=1 << 16, host=(1 << 30) + 1000 * (1 << 16), device=0)
    check_memory(est, free_host=est.host, free_device=None)
    check_memory(est, free_host=None, free_device=None)  # unknown: not checked
    with pytest.raises(ConfigError):
        check_memory(est, free_host=est.host - 1, free_device=None)
    on_gpu = MemoryEstimate(num_envs=1000, per_env=1 << 16, host=1 << 30, device=(1 << 29) + 1000 * (1 << 16))
    with pytest.raises(ConfigError):
        check_memory(on_gpu, free_host=1 << 40, free_device=on_gpu.device - 1)


def test_train_refuses_an_environment_count_that_cannot_fit_before_building_anything(tmp_path, monkeypatch):
    import newton_servo.rl.train as train_mod

    def no_env(*args, **kwargs):
        raise AssertionError("an environment was built")

    monkeypatch.setattr(train_mod, "ServoEnv", no_env)
    run = tmp_path / "run"
    assert run_main(train_cli.main, ["--device", "cpu", "--num-envs", "100000000", "--run-dir", str(run)]) == 2
    assert not run.exists()


def test_the_refusal_is_one_line_and_exit_status_2(tmp_path, repo_root):
    r = subprocess.run([sys.executable, "scripts/train.py", "--device", "cpu", "--num-envs", "100000000",
                        "--run-dir", str(tmp_path / "run")], cwd=repo_root, capture_output=True, text=True, timeout=300, check=False)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "100,000,000" in r.stderr


@pytest.mark.slow
def test_the_estimate_covers_a_measured_run():
    """Two fresh processes train 256 and 4,096 environments: the estimated growth lies within a factor of two of
    the measured growth of peak host memory, and above the measured peak of the larger."""
    from newton_servo.tools.memory import measure

    small, big = measure(256, "cpu"), measure(4096, "cpu")
    grown = big["host_peak"] - small["host_peak"]
    estimated = big["est_host"] - small["est_host"]
    assert 0.5 * grown <= estimated <= 2.0 * grown
    assert big["est_host"] >= big["host_peak"]
    assert check_run_fits(make_train_config("cpu", 4096, 0)).host == big["est_host"]
