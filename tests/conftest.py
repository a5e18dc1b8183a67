"""Shared fixtures and helpers: one `device` fixture (cpu always, cuda when present), small environments, the
analytic projection of the target sphere."""

from __future__ import annotations

import os

import numpy as np
import pytest
import warp as wp

wp.config.log_level = wp.LOG_WARNING
os.environ.setdefault("PYTHONUNBUFFERED", "1")


def _share_the_cores() -> None:
    """Under pytest-xdist, each worker (and the processes it starts) gets its share of the cores for torch's and
    MKL's threads: two workers of torch's default (every core each) on two cores oversubscribe them, and the training
    tests then ran 2-4x slower. Where the caller set OMP_NUM_THREADS, that stands."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers > 1 and "OMP_NUM_THREADS" not in os.environ:
        threads = str(max(1, (os.cpu_count() or 1) // workers))
        os.environ.update(OMP_NUM_THREADS=threads, MKL_NUM_THREADS=threads)


_share_the_cores()


def _devices() -> list[str]:
    wp.init()
    return ["cpu"] + (["cuda:0"] if wp.is_cuda_available() else [])


@pytest.fixture(params=_devices())
def device(request) -> str:
    return request.param


@pytest.fixture(scope="session")
def default_scene() -> str:
    from newton_servo.config import DEFAULT_SCENE
    from newton_servo.sim.scene import ensure_default_scene

    ensure_default_scene(DEFAULT_SCENE)
    return str(DEFAULT_SCENE)


def make_env(num_envs: int = 4, device: str = "cpu", **changes):
    """A small ServoEnv; `changes` are dotted config overrides (`"reward.weight_center": 1.0`)."""
    from newton_servo.config import EnvConfig, replace
    from newton_servo.sim.env import ServoEnv

    cfg = replace(EnvConfig(num_envs=num_envs, device=device), **changes)
    return ServoEnv(cfg)


@pytest.fixture(scope="session")
def repo_root() -> str:
    from newton_servo.config import REPO_ROOT

    return str(REPO_ROOT)


def ellipse_centre_px(target_rel_cam_w, radius, intrinsics):
    """Centre [px] of the ellipse a sphere projects to, for a camera looking along world +x (+z up).

    The rays (x, y, 1) tangent to a sphere at c (pinhole frame: x right, y down, z forward) form the
    conic M = c c^T - (|c|^2 - r^2) I; its centre solves M[:2, :2] x0 = -M[:2, 2].
    """
    fx, fy, cx, cy = intrinsics
    d = np.asarray(target_rel_cam_w, dtype=np.float64)
    c = np.array([-d[1], -d[2], d[0]])
    M = np.outer(c, c) - (c @ c - radius**2) * np.eye(3)
    x0 = np.linalg.solve(M[:2, :2], -M[:2, 2])
    return np.array([cx + fx * x0[0], cy + fy * x0[1]])


def random_in_frame_targets(rng, n, margin_px=3.0, depths=(1.2, 5.0)):
    """Target positions (relative to the camera) whose image lies inside the frame with a margin."""
    out = []
    while len(out) < n:
        depth = rng.uniform(*depths)
        rel = np.array([depth, rng.uniform(-0.8, 0.8) * depth * 0.6, rng.uniform(-0.8, 0.8) * depth * 0.45])
        c_px = ellipse_centre_px(rel, 0.25, (41.57, 41.57, 32.0, 24.0))
        r_px = 41.57 * 0.25 / np.sqrt(max(rel @ rel - 0.0625, 1e-6)) * 1.3
        if margin_px + r_px < c_px[0] < 64 - margin_px - r_px and margin_px + r_px < c_px[1] < 48 - margin_px - r_px:
            out.append(rel)
    return np.array(out)


def pytest_collection_modifyitems(config, items):
    """The tests marked `slow` (a minute or more on the 2-core CPU) first, in their files' order, so that pytest-xdist
    hands them out at the start and the two workers end together, not one running the longest test alone at the
    end."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
