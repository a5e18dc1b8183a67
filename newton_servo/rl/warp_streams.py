"""Warp's launches on torch's CUDA streams: the PPO update's fused losses and the rollout's environment step, run
on the stream torch is on, and captured with it into one CUDA graph (`newton_servo.rl.ppo_graph`,
`newton_servo.rl.rollout`). `torch_stream_for_warp` is empty on a CPU; `warp_joins_capture` is for a CUDA capture."""

from __future__ import annotations

from contextlib import contextmanager, nullcontext

import torch
import warp as wp


def torch_stream_for_warp(device):
    """A context in which Warp launches on torch's current CUDA stream (the stream of the update, a side stream or a
    capture); nothing on a CPU. One Warp stream object for the whole context: a second wrapper of the same stream,
    once collected, unregisters it from Warp and so ends what Warp knows of a capture on it."""
    if not str(device).startswith("cuda"):
        return nullcontext()
    return wp.ScopedStream(wp.stream_from_torch(torch.cuda.current_stream(device)), sync_enter=False)


@contextmanager
def warp_joins_capture(device):
    """Inside `torch.cuda.graph(...)`: Warp launches on the capturing stream and is told of the capture it joins
    (`wp.capture_begin(external=True)`), so that its kernels are recorded into torch's graph and it launches no graph
    of its own into it; one Warp stream object for the whole capture (`torch_stream_for_warp`)."""
    stream = wp.stream_from_torch(torch.cuda.current_stream(device))
    with wp.ScopedStream(stream, sync_enter=False):
        wp.capture_begin(stream=stream, external=True)
        try:
            yield
        finally:
            wp.capture_end(stream=stream)
