"""Whole training iterations against the environment alone (issue 30): `scripts/bench.py --train`.

For each environment count, the main job's recipe (`make_train_config`'s defaults, the Visual curriculum, the
12-D observation, rasterised) trains `warmup + iterations` PPO iterations in this process; the medians of the
measured iterations' collection (the rollout: the policy, the environment's step, rsl-rl's storage writes) and
update times give the training env-steps/s, beside the environment's own step (`rasterised`, the same count, the
same device) and the rollout with the actor in the loop (`rasterised+policy`). The gap between the simulator and
the learner is then one table: what the environment could give, what the rollout gives, what training gives.
"""

from __future__ import annotations

import statistics
import tempfile
import time

import torch

from newton_servo.tools.bench import bench_one

CPU_TRAIN_COUNTS = (1024,)
CUDA_TRAIN_COUNTS = (4096, 16384)


def measure_training(device: str, num_envs: int, iterations: int = 6, warmup: int = 2,
                     overrides: dict | None = None) -> dict:
    """Train `warmup + iterations` iterations of `num_envs` environments (in a temporary run folder); the medians of
    the last `iterations` ones, and `outside_ms`: the training loop's time outside every iteration's collection and
    update (its logging, checkpoints and preamble) per iteration."""
    from newton_servo.rl.train import train  # noqa: PLC0415 (defers newton and rsl-rl)
    from newton_servo.rl.train_config import make_train_config  # noqa: PLC0415

    cfg = make_train_config(device, num_envs, 0, iterations=warmup + iterations, save_interval=10**6,
                            overrides=overrides)
    with tempfile.TemporaryDirectory() as d:
        runner = train(cfg, f"{d}/run", quiet=True)
    rows = runner.history[warmup:]
    inside = sum(r["collect_s"] + r["learn_s"] for r in runner.history)
    collect = statistics.median(r["collect_s"] for r in rows)
    update = statistics.median(r["learn_s"] for r in rows)
    iteration = statistics.median(r["collect_s"] + r["learn_s"] for r in rows)
    samples = cfg.ppo.num_steps_per_env * num_envs
    threads = torch.get_num_threads()
    return {"num_envs": num_envs, "device": device, "iterations": iterations, "samples_per_iteration": samples,
            "collect_ms": collect * 1e3, "update_ms": update * 1e3, "iteration_ms": iteration * 1e3,
            "train_env_steps_per_s": samples / iteration, "rollout_env_steps_per_s": samples / collect,
            "outside_ms": (runner.train_wall_s - inside) / len(runner.history) * 1e3, "torch_threads": threads}


def run_train_bench(device: str, counts=None, iterations: int = 6, min_s: float = 2.0, progress=print,
                    rollout_graph: bool = False, threads=None, cpu_graphs=(True,), fused=(False,),
                    repeats: int = 1) -> list[dict]:
    """For each count: the environment alone, the environment with the actor, and whole training iterations (with
    `rollout_graph` on CUDA, a second training row with the rollout replayed as one CUDA graph; with `threads`, one
    training row per torch thread count, `torch.set_num_threads`; on a CPU, rows with and without the step graph as
    `cpu_graphs` says; a row per `ppo.fused_losses` setting in `fused`); the training rows `repeats` times over,
    alternated (A B A B)."""
    cuda = device.startswith("cuda")
    counts = counts or (CUDA_TRAIN_COUNTS if cuda else CPU_TRAIN_COUNTS)
    default_threads = torch.get_num_threads()
    rows = []
    for n in counts:
        for step_graph in cpu_graphs if not cuda else (True,):
            env_only = bench_one("rasterised", n, device, min_s=min_s, cpu_graph=step_graph)
            with_policy = bench_one("rasterised+policy", n, device, min_s=min_s, cpu_graph=step_graph)
            settings = [(g, k, f) for _ in range(repeats) for g in ((False, True) if rollout_graph else (False,))
                        for k in (threads or (None,)) for f in fused]
            for graph, k, f in settings:
                torch.set_num_threads(k or default_threads)
                try:
                    row = measure_training(device, n, iterations=iterations, overrides={
                        "ppo.cuda_graph_rollout": graph, "env.sim.cpu_graph": step_graph, "ppo.fused_losses": f})
                finally:
                    torch.set_num_threads(default_threads)
                row.update(env_env_steps_per_s=env_only["env_steps_per_s"], graph=env_only["graph"],
                           policy_env_steps_per_s=with_policy["env_steps_per_s"], rollout_graph=graph,
                           fused_losses=f)
                rows.append(row)
                _progress(progress, n, row)
    return rows


def _progress(progress, n: int, row: dict) -> None:
    if progress:
        progress(f"  {n:>8} envs{' (rollout graph)' if row['rollout_graph'] else ''}"
                 f"{' (fused losses)' if row.get('fused_losses') else ''}"
                 f"{'' if row['graph'] else ' (no step graph)'}: environment "
                 f"{row['env_env_steps_per_s']:,.0f}, with the actor {row['policy_env_steps_per_s']:,.0f}, "
                 f"training {row['train_env_steps_per_s']:,.0f} env-steps/s (iteration {row['iteration_ms']:.1f} ms: "
                 f"collection {row['collect_ms']:.1f}, update {row['update_ms']:.1f})")


def profile_update(device: str, num_envs: int, rows: int = 25, fused: bool = False) -> str:
    """torch.profiler's table (by self CPU time) of one PPO update of the main job's recipe (`fused`: with
    `ppo.fused_losses`), after a few iterations and a fresh rollout, with the update's wall-clock above it."""
    from torch.profiler import ProfilerActivity, profile  # noqa: PLC0415

    from newton_servo.rl.rollout import Rollout  # noqa: PLC0415
    from newton_servo.rl.train import train  # noqa: PLC0415
    from newton_servo.rl.train_config import make_train_config  # noqa: PLC0415

    cfg = make_train_config(device, num_envs, 0, iterations=4, save_interval=10**6,
                            overrides={"ppo.fused_losses": fused})
    with tempfile.TemporaryDirectory() as d:
        runner = train(cfg, f"{d}/run", quiet=True)
    alg, steps = runner.alg, cfg.ppo.num_steps_per_env
    rollout = Rollout(runner.env, alg, _NoLog(), steps)
    with torch.inference_mode():
        alg.compute_returns(rollout.collect(runner.env.get_observations()))
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        t0 = time.perf_counter()
        alg.update()
        wall = time.perf_counter() - t0
    head = (f"one PPO update at {num_envs:,} environments on {device} ({steps} steps, {cfg.ppo.num_learning_epochs} "
            f"epochs x {cfg.ppo.num_mini_batches} mini-batches of {steps * num_envs // cfg.ppo.num_mini_batches:,}), "
            f"{', fused losses' if fused else ''}, torch {torch.__version__}, {torch.get_num_threads()} threads: "
            f"{wall * 1e3:.1f} ms")
    return head + "\n" + prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows)


class _NoLog:
    """The rollout's statistics hook, doing nothing (a profile of the update needs none)."""

    def add_step(self) -> None:
        pass


def format_train_rows(rows: list[dict], machine: str) -> str:
    lines = [f"machine: {machine}", "",
             "| envs | step | rollout | losses | environment env-steps/s | with the actor | training env-steps/s | "
             "of the environment's | iteration ms | collection ms | update ms | outside ms | torch threads |",
             "|---:|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['num_envs']:,} | {'graph' if r['graph'] else 'kernels'} | "
                     f"{'graph' if r.get('rollout_graph') else 'eager'} | "
                     f"{'fused' if r.get('fused_losses') else 'torch'} | "
                     f"{r['env_env_steps_per_s']:,.0f} | {r['policy_env_steps_per_s']:,.0f} | "
                     f"{r['train_env_steps_per_s']:,.0f} | "
                     f"{100 * r['train_env_steps_per_s'] / r['env_env_steps_per_s']:.0f} % | {r['iteration_ms']:.1f} | "
                     f"{r['collect_ms']:.1f} | {r['update_ms']:.1f} | {r.get('outside_ms', float('nan')):.1f} | "
                     f"{r['torch_threads']} |")
    return "\n".join(lines)
