"""A differentiable window replayed as Warp graphs, CPU or CUDA (issue 29): the forward pass, the tape's backward pass
and the clearing of its gradients, each recorded once and then replayed, with the actor's torch layers run between
graphs.

On the 2-core CPU most of an APG window was Python's cost of some 2,500 Warp launches (argument packing, the tape's
adjoint lookup), not the kernels; on a GPU the same launches, one after another, kept the device waiting on Python (a
window of 512 environments no faster on an H200 than on the CPU). A window's launches are the same every time (every
step has its own buffers, and what changes between windows is written into those buffers outside the window), so a
Warp capture records them with their arguments once and replays them natively (CPU graphs, or CUDA graphs on Warp's
stream, on which the actor's torch layers also run). The actor's layers are torch, which a Warp capture does not
record: `SegmentedGraph` closes its graph before each of them, runs it, and opens the next, so a replay is graph,
layer, graph, ... in the recorded order. On a CPU the results are the eager window's bit for bit (the same kernels on
the same arrays in the same order; `tests/rl/test_window_graph.py`); on a GPU to float rounding (its atomic sums add
in no fixed order).
"""

from __future__ import annotations

import gc
from collections.abc import Callable
from contextlib import contextmanager

import torch
import warp as wp


def run_now(fn: Callable[[], None]) -> None:
    """The actor's torch work, run as it comes (no graph being recorded)."""
    fn()


class SegmentedGraph:
    """Warp work recorded as graphs (CPU or CUDA captures), cut at the Python steps the recorded body hands to it
    (`__call__`). On CUDA each step's torch kernels are recorded too, as a torch CUDA graph of their own (its
    temporaries from a memory pool that the segment's torch graphs share, safe as they replay in the order they were
    recorded), so that a replay launches graphs only."""

    def __init__(self, device):
        self.device = device
        self.plan: list = []
        self._open = False
        self._pool = torch.cuda.graph_pool_handle() if wp.get_device(device).is_cuda else None

    @property
    def recorded(self) -> bool:
        return bool(self.plan)

    def record(self, body: Callable[[], None]) -> None:
        """Run `body`, keeping its graphs and Python steps in order (each graph runs as it is closed, before the
        Python step after it). Python's garbage collector waits meanwhile: a collection inside a CUDA capture that
        frees an earlier rollout's graphs would break it (destroying a graph is not allowed while a stream captures)."""
        self.plan = []
        gc.collect()
        was_enabled = gc.isenabled()
        gc.disable()
        try:
            self._begin()
            try:
                body()
            finally:
                self._end()
        finally:
            if was_enabled:
                gc.enable()

    def __call__(self, step: Callable[[], None]) -> None:
        """Inside `record`: close the graph so far, run `step` (torch) and keep it (on CUDA, its torch graph's replay)
        as the plan's next step."""
        self._end()
        if self._pool is None:
            step()
            self.plan.append(step)
        else:
            self.plan.append(self._torch_graph(step))
        self._begin()

    def _torch_graph(self, step: Callable[[], None]) -> Callable[[], None]:
        """`step` recorded as a torch CUDA graph on the current stream (Warp's: `PolicyRollout` puts torch there) and
        run; returns its replay."""
        graph = torch.cuda.CUDAGraph()
        graph.capture_begin(pool=self._pool, capture_error_mode="thread_local")
        try:
            step()
        finally:
            graph.capture_end()
        graph.replay()
        return graph.replay

    def replay(self) -> None:
        for step in self.plan:
            if isinstance(step, wp.Graph):
                wp.capture_launch(step)
            else:
                step()

    def _begin(self) -> None:
        # every kernel of the window was loaded by the eager window before the first recording
        wp.capture_begin(device=self.device, force_module_load=False)
        self._open = True

    def _end(self) -> None:
        """Close the graph being recorded and run it (a capture records its launches without running them)."""
        if self._open:
            self._open = False
            graph = wp.capture_end(device=self.device)
            self.plan.append(graph)
            wp.capture_launch(graph)


class WindowGraphs:
    """A `PolicyRollout`'s window as three segmented graphs: `forward()` returns this object, whose `backward` and
    `zero` stand in for the `wp.Tape` the eager `record` returns. The first forward records the tape (`record_tape`,
    the rollout's eager record; the tape is kept: its launches name the same arrays every window); the first
    backward and zero record theirs."""

    def __init__(self, rollout, record_tape: Callable[[], wp.Tape]):
        self.rollout, self._record_tape = rollout, record_tape
        dev = rollout.env_cfg.device
        self._forward, self._backward, self._zero = SegmentedGraph(dev), SegmentedGraph(dev), SegmentedGraph(dev)
        self.tape: wp.Tape | None = None

    @contextmanager
    def _layers_cut(self, graph: SegmentedGraph):
        """The actor's torch layers handed to `graph` (cut there) while it records."""
        self.rollout.mlp.run = graph
        try:
            yield
        finally:
            self.rollout.mlp.run = run_now

    def forward(self) -> WindowGraphs:
        if self.tape is not None:
            self._forward.replay()
            return self
        with self._layers_cut(self._forward):
            self._forward.record(lambda: setattr(self, "tape", self._record_tape()))
        return self

    def backward(self, loss: wp.array, grads: dict | None = None) -> None:
        """The tape's backward pass from `loss` (a scalar whose gradient is 1) and the adjoints `grads`, as
        `wp.Tape.backward`. The adjoints are assigned before the graph, not in it (they are new arrays each
        window)."""
        for a, g in (grads or {}).items():
            a.grad.assign(g)
        if self._backward.recorded:
            self._backward.replay()
            return
        with self._layers_cut(self._backward):
            self._backward.record(lambda: self.tape.backward(loss=loss))

    def zero(self) -> None:
        """Every gradient the tape touched set to zero (`wp.Tape.zero`)."""
        if self._zero.recorded:
            self._zero.replay()
        else:
            self._zero.record(self.tape.zero)
