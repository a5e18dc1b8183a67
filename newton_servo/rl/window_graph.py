"""A differentiable window replayed as Warp CPU graphs (issue 29): the forward pass, the tape's backward pass and the
clearing of its gradients, each recorded once and then replayed, with the actor's torch layers run between graphs.

On the 2-core CPU most of an APG window was Python's cost of some 2,500 Warp launches (argument packing, the tape's
adjoint lookup), not the kernels. A window's launches are the same every time (every step has its own buffers, and
what changes between windows is written into those buffers outside the window), so Warp's CPU capture records them
with their arguments once and replays them natively. The actor's layers are torch, which a Warp capture does not
record: `SegmentedGraph` closes its graph before each of them, runs it, and opens the next, so a replay is graph,
layer, graph, ... in the recorded order. The results are the eager window's bit for bit (the same kernels on the same
arrays in the same order; `tests/rl/test_window_graph.py`).
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import contextmanager

import warp as wp


def run_now(fn: Callable[[], None]) -> None:
    """The actor's torch work, run as it comes (no graph being recorded)."""
    fn()


class SegmentedGraph:
    """Warp work recorded as CPU graphs, cut at the Python steps the recorded body hands to it (`__call__`)."""

    def __init__(self, device):
        self.device = device
        self.plan: list = []
        self._open = False

    @property
    def recorded(self) -> bool:
        return bool(self.plan)

    def record(self, body: Callable[[], None]) -> None:
        """Run `body`, keeping its graphs and Python steps in order (each graph runs as it is closed, before the
        Python step after it)."""
        self.plan = []
        self._begin()
        try:
            body()
        finally:
            self._end()

    def __call__(self, step: Callable[[], None]) -> None:
        """Inside `record`: close the graph so far, run `step` (torch) and keep it as the plan's next step."""
        self._end()
        step()
        self.plan.append(step)
        self._begin()

    def replay(self) -> None:
        for step in self.plan:
            if isinstance(step, wp.Graph):
                wp.capture_launch(step)
            else:
                step()

    def _begin(self) -> None:
        wp.capture_begin(device=self.device)
        self._open = True

    def _end(self) -> None:
        """Close the graph being recorded and run it (a CPU capture records its launches without running them)."""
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
