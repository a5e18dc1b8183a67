"""Memory a training run takes, estimated from its size before anything is allocated, and checked against what is
free: a run that cannot fit is refused with one line instead of being killed by the out-of-memory killer.

Per environment a run holds its camera images (colour and depth at the scene's resolution), its share of the
rollout storage (observations, actions, the action distribution, rewards, values, returns, advantages per
rollout step, and the update's mini-batch copies of them) and its simulation state (the Newton world and
contact buffers, our state arrays). The first two follow from the config; the third and the fixed cost of a
process (Python, torch, Warp, Newton and rsl-rl loaded, kernels built) are measured
(`scripts/bench.py --memory` reruns the measurement; README, "Memory").
"""

from __future__ import annotations

import dataclasses
import os
import pathlib

from newton_servo.config import DEFAULT_SCENE, OBS_DIMS, ConfigError
from newton_servo.kernels.task import PRIVILEGED_DIM
from newton_servo.rl.train_config import TrainConfig
from newton_servo.sim.scene import ensure_default_scene, read_scene

BYTES_PER_PIXEL = 4 + 4
"""A packed RGBA colour (uint32) and a forward depth (float32) per pixel and environment."""
BLOB_BYTES_PER_PIXEL = 4
"""A component label (int32) per pixel and environment, where the cue takes one blob (`perception.blob` not merged)."""
ROLLOUT_FLOATS_PER_STEP = 4 + 8 + 6
"""Per rollout step and environment besides the observations: actions (4), the Gaussian's mean and std (8),
reward, done, value, log-probability, return and advantage (6)."""
SIM_BYTES_PER_ENV = 32 * 1024
"""The simulation state of one environment (Newton's world with its contact buffers, our state arrays). Measured on
the CPU (2026-12-16, 64x48 px, 24 rollout steps), a run's peak resident memory grows by 36-64 KB per environment
between 64, 1,024, 4,096, 8,192 and 32,768 environments (50 KB from 64 to 32,768); with this term the estimate is
65 KB, above each of those slopes: an estimate is to err towards refusing."""
PROCESS_HOST_BYTES = int(1.5 * 2**30)
"""A training process's fixed host memory: Python with torch, Warp, Newton and rsl-rl loaded, kernels built. 0.8-0.9
GB here with the kernels cached; a first run on a fresh install compiles them in the process and keeps more resident
(a CI machine: 1.1 GB before its environments), so the estimate takes 1.5 GB."""
PROCESS_DEVICE_BYTES = int(0.6 * 2**30)
"""A process's fixed GPU memory (the CUDA context, torch's and Warp's pools): not measured, a bound."""


@dataclasses.dataclass(frozen=True)
class MemoryEstimate:
    """What a run takes [bytes]: per environment and in all, on the host and (training on a GPU) the device."""

    num_envs: int
    per_env: int
    host: int
    device: int
    """0 on the CPU."""


def estimate_memory(cfg: TrainConfig, resolution_px: tuple[int, int], num_critic_obs: int) -> MemoryEstimate:
    """The memory of a run of `cfg` with images of `resolution_px` (width, height) and a critic of
    `num_critic_obs` observations."""
    w, h = resolution_px
    steps = cfg.ppo.num_steps_per_env
    rollout = 2 * steps * (OBS_DIMS[cfg.env.obs] + num_critic_obs + ROLLOUT_FLOATS_PER_STEP) * 4
    pixel = BYTES_PER_PIXEL + (BLOB_BYTES_PER_PIXEL if cfg.env.perception.blob != "merged" else 0)
    per_env = w * h * pixel + rollout + SIM_BYTES_PER_ENV
    n = cfg.env.num_envs
    if cfg.env.device.startswith("cuda"):  # the arrays live on the device; the world is built on the host first
        return MemoryEstimate(n, per_env, PROCESS_HOST_BYTES + n * SIM_BYTES_PER_ENV, PROCESS_DEVICE_BYTES + n * per_env)
    return MemoryEstimate(n, per_env, PROCESS_HOST_BYTES + n * per_env, 0)


def free_host_bytes() -> int | None:
    """Host memory free to this process: the kernel's MemAvailable, capped by a cgroup's limit (a container)."""
    free = None
    try:
        for line in pathlib.Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                free = int(line.split()[1]) * 1024
    except OSError:
        try:
            free = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            return None
    for limit, used in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                        ("/sys/fs/cgroup/memory/memory.limit_in_bytes", "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            cap = pathlib.Path(limit).read_text().strip()
            if cap != "max" and int(cap) < 2**60:
                left = int(cap) - int(pathlib.Path(used).read_text().strip())
                free = left if free is None else min(free, left)
            break
        except (OSError, ValueError):
            continue
    return free


def free_device_bytes(device: str) -> int | None:
    """Free memory of a CUDA device (None off a GPU)."""
    if not device.startswith("cuda"):
        return None
    import torch  # noqa: PLC0415

    return int(torch.cuda.mem_get_info(torch.device(device))[0])


def _gb(n: int) -> str:
    return f"{n / 2**30:.1f} GB" if n < 2**40 else f"{n / 2**40:.1f} TB"


def check_memory(est: MemoryEstimate, free_host: int | None, free_device: int | None) -> None:
    """ConfigError (one line: the estimate, what is free, the most environments that fit) where the run will
    not fit; None for unknown free memory is not checked."""
    for where, need, free, fixed in (("host", est.host, free_host, est.host - est.num_envs * est.per_env),
                                     ("GPU", est.device, free_device, est.device - est.num_envs * est.per_env)):
        if free is None or need <= free or need == 0:
            continue
        if where == "host" and est.device:  # on a GPU the host holds only the world as it is built
            fixed, per = PROCESS_HOST_BYTES, SIM_BYTES_PER_ENV
        else:
            per = est.per_env
        fits = max(0, (free - fixed) // per)
        raise ConfigError(f"{est.num_envs:,} environments need about {_gb(need)} of {where} memory "
                          f"({per / 1024:.0f} KB each plus {_gb(fixed)}), but {_gb(free)} is free: use at most "
                          f"{fits:,} (--num-envs)")


def check_run_fits(cfg: TrainConfig) -> MemoryEstimate:
    """Refuse (ConfigError) a run of `cfg` that will not fit this machine's free memory; its estimate otherwise."""
    sc = cfg.env.scene
    if sc.path == DEFAULT_SCENE:
        ensure_default_scene(sc.path)
    info = read_scene(sc.path, sc.drone_prim, sc.camera_prim, sc.target_prim)
    critic = OBS_DIMS[cfg.env.obs] + (PRIVILEGED_DIM if cfg.env.privileged_critic else 0)
    est = estimate_memory(cfg, (info.camera.width, info.camera.height), critic)
    check_memory(est, free_host_bytes(), free_device_bytes(cfg.env.device))
    return est
