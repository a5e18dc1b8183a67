"""Training windows of the differentiable simulation (issue 29): `scripts/bench.py --diff`.

For each environment count, APG or SHAC (`--algorithm`, with `--config`'s overrides: e.g. `configs/shac_60s.json`,
its time limit left out) trains `warmup + iterations` windows in this process, with the window graphs
(`apg.window_graph`) on and, where asked, off; the medians of the measured windows give the window's time, split into
its forward pass on the tape (`collect_s`) and the rest (the backward pass, the critic's fit, Adam, the next window's
start), and the training env-steps/s. A window's kernels are launched once at `warmup` (compiled before the clock,
`PolicyRollout.warm_up`), so the rows time training alone.
"""

from __future__ import annotations

import statistics
import tempfile

import torch

CPU_DIFF_COUNTS = (128, 512)
CUDA_DIFF_COUNTS = (512, 2048, 4096, 8192, 16384)


def measure_windows(device: str, num_envs: int, algorithm: str = "shac", window_graph: bool = True,
                    iterations: int = 10, warmup: int = 3, overrides: dict | None = None) -> dict:
    """Train `warmup + iterations` windows of `num_envs` environments (in a temporary run folder, no time limit);
    the medians of the last `iterations`."""
    from newton_servo.config import flatten_overrides  # noqa: PLC0415
    from newton_servo.rl.apg import train_apg  # noqa: PLC0415 (defers newton)
    from newton_servo.rl.train_config import make_train_config  # noqa: PLC0415

    # the file's fields, then the bench's own (its window count too: a recipe's `iterations` would run them all)
    changes = {**flatten_overrides(overrides or {}), "algorithm": algorithm, "apg.window_graph": window_graph,
               "apg.time_limit_s": 0.0, "policy_selection": "last", "iterations": warmup + iterations,
               "save_interval": 10**6}
    cfg = make_train_config(device, num_envs, 0, overrides=changes)
    with tempfile.TemporaryDirectory() as d:
        rows = train_apg(cfg, f"{d}/run", quiet=True).history[warmup:]
    forward = statistics.median(r["collect_s"] for r in rows)
    rest = statistics.median(r["learn_s"] for r in rows)
    window = statistics.median(r["collect_s"] + r["learn_s"] for r in rows)
    samples = cfg.apg.horizon * num_envs
    return {"num_envs": num_envs, "device": device, "algorithm": algorithm, "window_graph": window_graph,
            "horizon": cfg.apg.horizon, "iterations": len(rows), "window_ms": window * 1e3,
            "forward_ms": forward * 1e3, "rest_ms": rest * 1e3, "windows_per_s": 1.0 / window,
            "train_env_steps_per_s": samples / window, "torch_threads": torch.get_num_threads()}


def run_diff_bench(device: str, counts=None, algorithm: str = "shac", iterations: int = 10,
                   graphs=(False, True), overrides: dict | None = None, progress=print) -> list[dict]:
    """A row per count and window-graph setting (`graphs`)."""
    counts = counts or (CUDA_DIFF_COUNTS if device.startswith("cuda") else CPU_DIFF_COUNTS)
    rows = []
    for n in counts:
        for graph in graphs:
            rows.append(measure_windows(device, n, algorithm, graph, iterations, overrides=overrides))
            r = rows[-1]
            if progress:
                progress(f"  {n:>7,} envs, {'graphs' if graph else 'eager'}: window {r['window_ms']:.1f} ms "
                         f"(forward {r['forward_ms']:.1f}, the rest {r['rest_ms']:.1f}), "
                         f"{r['train_env_steps_per_s']:,.0f} env-steps/s")
    return rows


def format_diff_rows(rows: list[dict], machine: str) -> str:
    lines = [f"machine: {machine}", "",
             "| algorithm | envs | window | window ms | forward ms | backward, critic, Adam, advance ms | windows/s | "
             "training env-steps/s | torch threads |",
             "|---|---:|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['algorithm']} | {r['num_envs']:,} | {'graphs' if r['window_graph'] else 'eager'} | "
                     f"{r['window_ms']:.1f} | {r['forward_ms']:.1f} | {r['rest_ms']:.1f} | {r['windows_per_s']:.1f} | "
                     f"{r['train_env_steps_per_s']:,.0f} | {r['torch_threads']} |")
    return "\n".join(lines)
