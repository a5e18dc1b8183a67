"""Shared fixtures: one `device` fixture (cpu always, cuda when present) and small environments."""

from __future__ import annotations

import os

import pytest
import warp as wp

wp.config.log_level = wp.LOG_WARNING
os.environ.setdefault("PYTHONUNBUFFERED", "1")


def _devices() -> list[str]:
    wp.init()
    return ["cpu"] + (["cuda:0"] if wp.is_cuda_available() else [])


@pytest.fixture(params=_devices())
def device(request) -> str:
    return request.param


@pytest.fixture(scope="session")
def default_scene() -> str:
    from newton_servo.config import DEFAULT_SCENE
    from newton_servo.scene import ensure_default_scene

    ensure_default_scene(DEFAULT_SCENE)
    return str(DEFAULT_SCENE)


def make_env(num_envs: int = 4, device: str = "cpu", **changes):
    """A small ServoEnv; `changes` are dotted config overrides (`"reward.weight_center": 1.0`)."""
    from newton_servo.config import EnvConfig, replace
    from newton_servo.env import ServoEnv

    cfg = replace(EnvConfig(num_envs=num_envs, device=device), **changes)
    return ServoEnv(cfg)


@pytest.fixture(scope="session")
def repo_root() -> str:
    from newton_servo.config import REPO_ROOT

    return str(REPO_ROOT)
