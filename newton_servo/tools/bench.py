"""Throughput benchmark: environment steps per second (one env-step = one policy step of one env).

Modes: `physics` (actions and the Newton substeps), `rasterised` and `raytraced` (the whole step
with that perception path), and `rasterised+policy` (the training setting: the actor's forward pass
in the loop). Each measured step is one captured graph launch: a CUDA graph, or on a CPU Warp's CPU graph
(`sim.cpu_graph`; `cpu_graph=False` launches the kernels one by one, as before it).
"""

from __future__ import annotations

import statistics
import time

import torch
import warp as wp

from newton_servo.config import GPU_NUM_ENVS, EnvConfig, replace
from newton_servo.config.presets import with_realism

MODES = ("physics", "rasterised", "raytraced", "rasterised+policy")
CPU_COUNTS = (256, 1024, 4096)
CUDA_COUNTS = (1024, 4096, 16384, 65536, 262144)
CUDA_RAYTRACE_COUNTS = (1024, 4096, 16384, 65536)


def _time(fn, device: str, min_s: float, warmup: int) -> float:
    """Seconds per call of fn, measured for at least min_s after warmup calls."""
    for _ in range(warmup):
        fn()
    wp.synchronize_device(device)
    n, t0 = 0, time.perf_counter()
    while True:
        fn()
        n += 1
        if n % 8 == 0:
            wp.synchronize_device(device)
            if time.perf_counter() - t0 >= min_s:
                return (time.perf_counter() - t0) / n


def _point(mode: str, num_envs: int, device: str, solver: str, realism: str, blob: str, cpu_graph: bool,
           blob_threads: int | None = None):
    """One measuring point built: (the step function, its row without the timing)."""
    from rsl_rl.models import MLPModel  # noqa: PLC0415 (defers rsl-rl and newton: argument errors come fast)

    from newton_servo.sim.env import ServoEnv  # noqa: PLC0415 (defers newton)

    perception = "raytraced" if mode == "raytraced" else "rasterised"
    cfg = with_realism(EnvConfig(num_envs=num_envs, device=device), realism)
    cfg = replace(cfg, **{"perception.mode": perception, "sim.solver": solver, "perception.blob": blob,
                          "sim.cpu_graph": cpu_graph, "perception.blob_threads": blob_threads})
    t_build = time.perf_counter()
    env = ServoEnv(cfg)
    build_s = time.perf_counter() - t_build
    g = torch.Generator().manual_seed(0)  # every point of a run flies the same actions (the same scenes to draw)
    actions = ((torch.rand(num_envs, 4, generator=g) * 2 - 1) * 0.3).to(device)
    actions[:, 0] += env.hover_action
    if mode == "physics":
        def fn():
            env.step_physics(actions)
    elif mode == "rasterised+policy":
        obs = env.get_observations()
        actor = MLPModel(obs, {"actor": ["policy"]}, "actor", 4, hidden_dims=[64, 64], activation="elu",
                         distribution_cfg={"class_name": "GaussianDistribution", "init_std": 1.0}).to(device)
        state = {"obs": obs}

        def fn():
            with torch.inference_mode():
                a = actor(state["obs"], stochastic_output=True)
                state["obs"] = env.step(a)[0]
    else:
        def fn():
            env.step(actions)
    return fn, {"mode": mode, "realism": realism, "blob": blob, "blob_threads": blob_threads, "num_envs": num_envs,
                "device": device, "solver": solver, "graph": env.graphed, "build_s": build_s}


def _timed(row: dict, sec: float) -> dict:
    return {**row, "step_ms": sec * 1e3, "env_steps_per_s": row["num_envs"] / sec}


def bench_one(mode: str, num_envs: int, device: str, min_s: float = 2.0, solver: str = "semi_implicit",
              realism: str = "ideal", blob: str = "merged", cpu_graph: bool = True,
              blob_threads: int | None = None) -> dict:
    fn, row = _point(mode, num_envs, device, solver, realism, blob, cpu_graph, blob_threads)
    return _timed(row, _time(fn, device, min_s, warmup=5))


def bench_side_by_side(points: list[dict], device: str, min_s: float = 2.0, chunk_s: float = 0.25) -> list[dict]:
    """Several points (`bench_one`'s keyword arguments each) built side by side and stepped in turn, a chunk of
    about `chunk_s` each, until each has run `min_s`: a shared machine's drift in speed (here up to 1.8x within
    minutes) falls on all of them alike. A point's time a step is the median of its chunks' (a burst of slowness
    that hits one chunk does not move it); `chunk_ms` keeps them all. One row per point, as `bench_one`'s."""
    built = [_point(p["mode"], p["num_envs"], device, p.get("solver", "semi_implicit"), p.get("realism", "ideal"),
                    p.get("blob", "merged"), p.get("cpu_graph", True), p.get("blob_threads")) for p in points]
    chunk = [max(1, round(chunk_s / _time(fn, device, 0.05, warmup=5))) for fn, _ in built]
    times, spent = [[] for _ in built], [0.0] * len(built)
    while min(spent) < min_s:
        for k, (fn, _) in enumerate(built):
            wp.synchronize_device(device)
            t0 = time.perf_counter()
            for _ in range(chunk[k]):
                fn()
            wp.synchronize_device(device)
            dt = time.perf_counter() - t0
            spent[k] += dt
            times[k].append(dt / chunk[k])
    return [{**_timed(row, statistics.median(times[k])), "chunk_ms": [t * 1e3 for t in times[k]]}
            for k, (_, row) in enumerate(built)]


def run_bench(device: str, counts=None, modes=MODES, min_s: float = 2.0, solver: str = "semi_implicit",
              raytrace_counts=None, progress=print, realisms=("ideal",), blobs=("merged",),
              cpu_graphs=(True,), blob_threads=(None,)) -> list[dict]:
    """Every mode at its environment counts, under each realism preset and blob rule (`largest` and `nearest` once
    per `blob_threads` value: bands an environment, None the default rule), on a CPU with and without its
    step graph as `cpu_graphs` says. The points of one mode and count that differ only in those are measured side
    by side (`bench_side_by_side`), so that their shares compare the code, not the machine's moment."""
    cuda = device.startswith("cuda")
    policy_counts = (GPU_NUM_ENVS,) if not counts else (min(counts),)  # the training size, unless counts were chosen
    counts = counts or (CUDA_COUNTS if cuda else CPU_COUNTS)
    raytrace_counts = raytrace_counts or (CUDA_RAYTRACE_COUNTS if cuda else tuple(c for c in counts if c <= 256))
    rows = []
    for mode in modes:
        if mode == "rasterised+policy":
            mode_counts = policy_counts
        elif mode == "raytraced":
            mode_counts = raytrace_counts
        else:
            mode_counts = counts
        for n in mode_counts:
            group = [{"mode": mode, "num_envs": n, "solver": solver, "realism": realism, "blob": blob,
                      "cpu_graph": graph, "blob_threads": bands}
                     for realism in realisms for blob in (blobs if mode != "physics" else ("merged",))
                     for bands in (blob_threads if blob != "merged" else (None,))
                     for graph in (cpu_graphs if not cuda else (True,))]
            if len(group) == 1:
                measured = [bench_one(device=device, min_s=min_s, **group[0])]
            else:
                measured = bench_side_by_side(group, device, min_s=min_s)
            for row in measured:
                rows.append(row)
                if progress:
                    kernels = "" if row["graph"] else " (no graph)"
                    progress(f"  {mode:>18} {row['realism']:>9} {blob_label(row):>10} {n:>8} envs{kernels}: "
                             f"{row['env_steps_per_s']:>14,.0f} env-steps/s ({row['step_ms']:.3f} ms/step)")
    return rows


def blob_label(row: dict) -> str:
    """A row's blob rule, with its bands an environment where they were set (`nearest/8`)."""
    blob, bands = row.get("blob", "merged"), row.get("blob_threads")
    return f"{blob}/{bands}" if bands else blob


def format_rows(rows: list[dict], machine: str) -> str:
    """The rows as a table; with several realism presets or blob rules, each one's env-steps/s as a share of the
    ideal vehicle's with the merged cue (SPEC 2's), with the step graph as the row's."""
    plain = lambda r: r.get("realism", "ideal") == "ideal" and r.get("blob", "merged") == "merged"  # noqa: E731
    ideal = {(r["mode"], r["num_envs"], r["graph"]): r["env_steps_per_s"] for r in rows if plain(r)}
    lines = [f"machine: {machine}", "",
             "| mode | realism | blob | envs | step graph | env-steps/s | ms/step | of ideal, merged |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        base = ideal.get((r["mode"], r["num_envs"], r["graph"]))
        share = f"{100 * r['env_steps_per_s'] / base:.0f} %" if base else "-"
        lines.append(f"| {r['mode']} | {r.get('realism', 'ideal')} | {blob_label(r)} | {r['num_envs']:,} | "
                     f"{'yes' if r['graph'] else 'no'} | {r['env_steps_per_s']:,.0f} | {r['step_ms']:.3f} | {share} |")
    peak = {}
    for r in (r for r in rows if plain(r)):
        if r["env_steps_per_s"] > peak.get(r["mode"], {}).get("env_steps_per_s", 0):
            peak[r["mode"]] = r
    lines += ["", "peak: " + "; ".join(f"{m} {r['env_steps_per_s']:,.0f} at {r['num_envs']:,} envs"
                                      for m, r in peak.items())]
    return "\n".join(lines)

