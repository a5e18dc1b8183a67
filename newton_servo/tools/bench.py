"""Throughput benchmark: environment steps per second (one env-step = one policy step of one env).

Modes: `physics` (actions and the Newton substeps), `rasterised` and `raytraced` (the whole step
with that perception path), and `rasterised+policy` (the training setting: the actor's forward pass
in the loop). Each measured step is one captured graph launch: a CUDA graph, or on a CPU Warp's CPU graph
(`sim.cpu_graph`; `cpu_graph=False` launches the kernels one by one, as before it).
"""

from __future__ import annotations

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


def bench_one(mode: str, num_envs: int, device: str, min_s: float = 2.0, solver: str = "semi_implicit",
              realism: str = "ideal", blob: str = "merged", cpu_graph: bool = True) -> dict:
    from rsl_rl.models import MLPModel  # noqa: PLC0415 (defers rsl-rl and newton: argument errors come fast)

    from newton_servo.sim.env import ServoEnv  # noqa: PLC0415 (defers newton)

    perception = "raytraced" if mode == "raytraced" else "rasterised"
    cfg = with_realism(EnvConfig(num_envs=num_envs, device=device), realism)
    cfg = replace(cfg, **{"perception.mode": perception, "sim.solver": solver, "perception.blob": blob,
                          "sim.cpu_graph": cpu_graph})
    t_build = time.perf_counter()
    env = ServoEnv(cfg)
    build_s = time.perf_counter() - t_build
    actions = (torch.rand(num_envs, 4, device=device) * 2 - 1) * 0.3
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
    sec = _time(fn, device, min_s, warmup=5)
    return {"mode": mode, "realism": realism, "blob": blob, "num_envs": num_envs, "device": device, "solver": solver, "graph": env.graphed,
            "step_ms": sec * 1e3, "env_steps_per_s": num_envs / sec, "build_s": build_s}


def run_bench(device: str, counts=None, modes=MODES, min_s: float = 2.0, solver: str = "semi_implicit",
              raytrace_counts=None, progress=print, realisms=("ideal",), blobs=("merged",),
              cpu_graphs=(True,)) -> list[dict]:
    """Every mode at its environment counts, under each realism preset and blob rule in turn, on a CPU with and
    without its step graph as `cpu_graphs` says (side by side in one run)."""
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
            for realism in realisms:
                for blob in blobs if mode != "physics" else ("merged",):
                    for graph in cpu_graphs if not cuda else (True,):
                        row = bench_one(mode, n, device, min_s=min_s, solver=solver, realism=realism, blob=blob,
                                        cpu_graph=graph)
                        rows.append(row)
                        if progress:
                            kernels = "" if row["graph"] else " (no graph)"
                            progress(f"  {mode:>18} {realism:>9} {blob:>7} {n:>8} envs{kernels}: "
                                     f"{row['env_steps_per_s']:>14,.0f} env-steps/s ({row['step_ms']:.3f} ms/step)")
    return rows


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
        lines.append(f"| {r['mode']} | {r.get('realism', 'ideal')} | {r.get('blob', 'merged')} | {r['num_envs']:,} | "
                     f"{'yes' if r['graph'] else 'no'} | {r['env_steps_per_s']:,.0f} | {r['step_ms']:.3f} | {share} |")
    peak = {}
    for r in (r for r in rows if plain(r)):
        if r["env_steps_per_s"] > peak.get(r["mode"], {}).get("env_steps_per_s", 0):
            peak[r["mode"]] = r
    lines += ["", "peak: " + "; ".join(f"{m} {r['env_steps_per_s']:,.0f} at {r['num_envs']:,} envs"
                                      for m, r in peak.items())]
    return "\n".join(lines)

