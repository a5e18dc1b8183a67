"""Where a step's time goes: each Warp kernel's time per environment step.

The step runs without its graph (each kernel launched on its own, so each can be timed; a graph launch is one
activity), for `steps` steps after a warm-up, and every kernel's time is summed by name. On CUDA the times are
the kernels' device times from CUDA events (Warp's activity timing); on a CPU, where a launch runs the kernel before
it returns, each `wp.launch` is timed on the wall clock for the duration of the measurement (its Python side
included). The graphed step's time is measured beside it, so the table says how much of the sum the graph keeps.
"""

from __future__ import annotations

import contextlib
import re
import time

import torch
import warp as wp

from newton_servo.config import EnvConfig, replace

_HASH = re.compile(r"_[0-9a-f]{6,}$")


def kernel_name(activity: str) -> str:
    """A Warp activity's kernel name without its module hash (`forward kernel rasterize_rows_1a2b3c4` ->
    `rasterize_rows`); other activities (copies, fills, built-in kernels) keep their names."""
    if activity.startswith("forward kernel "):
        return _HASH.sub("", activity.removeprefix("forward kernel "))
    return activity


def aggregate(results, steps: int) -> list[dict]:
    """Warp `TimingResult`s of `steps` steps summed per kernel (or copy, fill): launches and milliseconds per step,
    share of the sum; the largest first."""
    totals: dict[str, list[float]] = {}
    for r in results:
        t = totals.setdefault(kernel_name(r.name), [0, 0.0])
        t[0] += 1
        t[1] += r.elapsed
    whole = sum(ms for _, ms in totals.values()) or 1.0
    rows = [{"kernel": k, "launches_per_step": n / steps, "ms_per_step": ms / steps, "share": ms / whole}
            for k, (n, ms) in totals.items()]
    return sorted(rows, key=lambda r: -r["ms_per_step"])


class _Timing:  # a TimingResult's fields
    def __init__(self, name: str, elapsed_ms: float):
        self.name, self.filter, self.elapsed = name, wp.TIMING_KERNEL, elapsed_ms


@contextlib.contextmanager
def _cpu_launch_timing(results: list):
    """While open, every `wp.launch` appends its wall-clock milliseconds (a CPU kernel runs before it returns)."""
    launch = wp.launch

    def timed(kernel, *args, **kwargs):
        t0 = time.perf_counter()
        out = launch(kernel, *args, **kwargs)
        results.append(_Timing(f"forward kernel {getattr(kernel, 'key', kernel)}", (time.perf_counter() - t0) * 1e3))
        return out

    wp.launch = timed
    try:
        yield results
    finally:
        wp.launch = launch


def time_kernels(num_envs: int, device: str, steps: int = 20, blob: str = "merged", realism: str = "ideal") -> dict:
    """The rasterised step's kernels at `num_envs` environments: one row per kernel, with their sum and the graphed
    step's milliseconds (module doc)."""
    cuda = str(device).startswith("cuda")
    from newton_servo.config.presets import with_realism  # noqa: PLC0415
    from newton_servo.sim.env import ServoEnv  # noqa: PLC0415 (defers newton)

    rows, graphed_ms = None, None
    for graph in (False, True):
        cfg = with_realism(EnvConfig(num_envs=num_envs, device=device), realism)
        cfg = replace(cfg, **{"perception.mode": "rasterised", "perception.blob": blob, "sim.use_cuda_graph": graph,
                              "sim.cpu_graph": graph})
        env = ServoEnv(cfg)
        actions = (torch.rand(num_envs, 4, device=device) * 2 - 1) * 0.3
        actions[:, 0] += env.hover_action
        for _ in range(5):
            env.step(actions)
        wp.synchronize_device(device)
        if not graph and cuda:
            wp.timing_begin(cuda_filter=wp.TIMING_ALL)
            for _ in range(steps):
                env.step(actions)
            rows = aggregate(wp.timing_end(), steps)
        elif not graph:
            with _cpu_launch_timing([]) as results:
                for _ in range(steps):
                    env.step(actions)
            rows = aggregate(results, steps)
        else:
            t0 = time.perf_counter()
            for _ in range(steps):
                env.step(actions)
            wp.synchronize_device(device)
            graphed_ms = (time.perf_counter() - t0) / steps * 1e3 if env.graphed else None
        del env
    return {"num_envs": num_envs, "device": device, "blob": blob, "realism": realism, "steps": steps,
            "kernels": rows, "eager_sum_ms": sum(r["ms_per_step"] for r in rows), "graphed_step_ms": graphed_ms}


def format_kernel_times(result: dict, machine: str) -> str:
    """One table of a `time_kernels` result."""
    graphed = result["graphed_step_ms"]
    lines = [f"machine: {machine}; {result['num_envs']:,} envs, rasterised, blob {result['blob']}, "
             f"{result['realism']}; {result['steps']} steps",
             f"kernels' {'device' if str(result['device']).startswith('cuda') else 'wall-clock'} time "
             f"{result['eager_sum_ms']:.3f} ms/step; graphed step "
             + (f"{graphed:.3f} ms/step" if graphed is not None else "not captured"), "",
             "| kernel | launches/step | ms/step | share |", "|---|---|---|---|"]
    for r in result["kernels"]:
        lines.append(f"| {r['kernel']} | {r['launches_per_step']:g} | {r['ms_per_step']:.4f} | "
                     f"{100 * r['share']:.1f} % |")
    return "\n".join(lines)
