"""Where code runs: the device a job asks for, the torchrun rank, and the machine's name for a record."""

from __future__ import annotations

import os
import platform

import torch
import warp as wp

from newton_servo.config import ConfigError


def resolve_device(device: str | None) -> str:
    """`auto` (or None): the first CUDA device when torch and Warp both see one, else the CPU."""
    if device in (None, "auto"):
        return "cuda:0" if torch.cuda.is_available() and wp.is_cuda_available() else "cpu"
    if device.startswith("cuda") and not (torch.cuda.is_available() and wp.is_cuda_available()):
        raise ConfigError(f"device '{device}' asked for, but no CUDA device is available")
    if device != "cpu" and not device.startswith("cuda"):
        raise ConfigError(f"device must be cpu, cuda, cuda:N or auto, got '{device}'")
    if device.startswith("cuda:"):
        index = device.split(":", 1)[1]
        if not index.isdigit():
            raise ConfigError(f"device must be cpu, cuda, cuda:N or auto, got '{device}'")
        if int(index) >= torch.cuda.device_count():
            raise ConfigError(f"device '{device}' asked for, but this machine has {torch.cuda.device_count()} CUDA "
                              f"device(s): cuda:0 to cuda:{torch.cuda.device_count() - 1}")
    return "cuda:0" if device == "cuda" else device


def dist_info() -> tuple[int, int, int]:
    """(world size, global rank, local rank) from torchrun's environment variables."""
    return int(os.getenv("WORLD_SIZE", "1")), int(os.getenv("RANK", "0")), int(os.getenv("LOCAL_RANK", "0"))


def machine_name(device: str) -> str:
    """The GPU's name for a CUDA device, else the CPU model and its visible cores."""
    if device.startswith("cuda"):
        return torch.cuda.get_device_name(torch.device(device))
    try:
        model = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        model = platform.processor() or "cpu"
    return f"{model} ({os.cpu_count()} cores visible)"


def rank_device(device: str) -> str:
    """Under torchrun, one GPU per rank: `cuda:<LOCAL_RANK>` for a CUDA device; any other device as it is."""
    world, _, local_rank = dist_info()
    return f"cuda:{local_rank}" if world > 1 and device.startswith("cuda") else device
