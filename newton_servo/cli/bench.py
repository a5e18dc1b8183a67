"""`scripts/bench.py`: environment steps per second for each mode and environment count (with `--train`, whole
training iterations beside the environment alone; with `--diff`, the differentiable simulation's training windows)."""

from __future__ import annotations

import platform

from newton_servo.cli import ArgumentParser, existing_file, parse_overrides, positive_float, positive_int, run_main
from newton_servo.config import SolverKind, choices
from newton_servo.config.presets import PRESETS
from newton_servo.devices import machine_name, resolve_device
from newton_servo.runio import atomic_write_json
from newton_servo.tools.bench import MODES, format_rows, run_bench


def main(argv: list[str]) -> int:
    p = ArgumentParser(prog="bench.py", description=__doc__.split(":", 1)[1].strip())
    p.add_argument("--device", default="auto")
    p.add_argument("--counts", type=positive_int, nargs="+", help="environment counts (default per device)")
    p.add_argument("--raytrace-counts", type=positive_int, nargs="+", help="environment counts of the ray-traced mode")
    p.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    p.add_argument("--seconds", type=positive_float, default=2.0, help="measuring time per point")
    p.add_argument("--solver", choices=choices(SolverKind), default="semi_implicit")
    p.add_argument("--realism", nargs="+", choices=list(PRESETS), default=["ideal"],
                   help="realism presets to measure side by side (e.g. ideal crazyflie: each as a share of ideal)")
    p.add_argument("--blob", nargs="+", choices=["merged", "largest", "nearest"], default=["merged"],
                   help="blob rules of the cue to measure side by side (e.g. merged nearest: each as a share of merged)")
    p.add_argument("--blob-threads", type=positive_int, nargs="+",
                   help="largest and nearest: a row per value of perception.blob_threads (bands of rows an "
                        "environment on a GPU) instead of the default rule's")
    p.add_argument("--memory", action="store_true",
                   help="measure the memory of training runs of --counts environments against the estimate instead")
    p.add_argument("--train", action="store_true",
                   help="measure whole PPO iterations (collection + update) of the main job's recipe at --counts "
                        "environments beside the environment alone instead")
    p.add_argument("--iterations", type=positive_int, default=6, help="--train: measured iterations per count")
    p.add_argument("--threads", type=positive_int, nargs="+",
                   help="--train: a training row per torch thread count (default: torch's own)")
    p.add_argument("--rollout-graph", action="store_true",
                   help="--train on CUDA: a second row per count with the rollout replayed as one CUDA graph")
    p.add_argument("--fused-losses", choices=["on", "off", "both"], default="off",
                   help="--train: the update's losses in Warp kernels (ppo.fused_losses), torch's (off), or a row of "
                        "each, alternated (both)")
    p.add_argument("--repeats", type=positive_int, default=1,
                   help="--train: the training rows this many times over, alternated (A B A B)")
    p.add_argument("--profile-update", action="store_true",
                   help="--train: also print torch.profiler's table of one PPO update at the first count")
    p.add_argument("--sb3", action="store_true",
                   help="Stable-Baselines3 PPO's training env-steps/s on the one-environment wrapper and on the "
                        "vector adapter at the first of --counts (default 1,024) environments, CPU (the sb3 extra)")
    p.add_argument("--cpu-graph", choices=["on", "off", "both"], default="on",
                   help="on a CPU: each step as Warp's CPU graph (on, the default), its kernels launched one by one "
                        "(off), or a row of each side by side (both); with --train too")
    p.add_argument("--kernels", action="store_true",
                   help="each Warp kernel's time per rasterised step at --counts environments (the step launched "
                        "kernel by kernel, beside the graphed step; CUDA: device time, CPU: each launch's wall "
                        "clock) instead")
    p.add_argument("--diff", action="store_true",
                   help="time the differentiable simulation's training windows (APG/SHAC) at --counts environments, "
                        "with the window graphs and without, instead")
    p.add_argument("--algorithm", choices=["apg", "shac"], default="shac", help="--diff: the algorithm")
    p.add_argument("--config", type=existing_file, help="--diff: JSON file of config overrides (its time limit is "
                                                       "left out), e.g. configs/shac_60s.json")
    p.add_argument("--window-graph", choices=["on", "off", "both"], default="both",
                   help="--diff: rows with the window graphs, without, or both (the default)")
    p.add_argument("--json", help="write the rows here")
    args = p.parse_args(argv)
    device = resolve_device(args.device)
    machine = machine_name(device)
    args.cpu_graphs = {"on": (True,), "off": (False,), "both": (False, True)}[args.cpu_graph]
    if args.memory:
        return _memory(args, device, machine)
    if args.train:
        return _train(args, device, machine)
    if args.sb3:
        return _sb3(args, machine_name("cpu"))
    if args.kernels:
        return _kernels(args, device, machine)
    if args.diff:
        return _diff(args, device, machine)
    print(f"[newton-servo] benchmark on {device}: {machine}", flush=True)
    rows = run_bench(device, counts=args.counts, modes=args.modes, min_s=args.seconds, solver=args.solver,
                     raytrace_counts=args.raytrace_counts, progress=lambda s: print(s, flush=True),
                     realisms=tuple(args.realism), blobs=tuple(args.blob), cpu_graphs=args.cpu_graphs,
                     blob_threads=tuple(args.blob_threads or (None,)))
    if args.json:
        atomic_write_json(args.json, {"machine": machine, "device": device, "seconds_per_point": args.seconds,
                                      "solver": args.solver, "python": platform.python_version(), "rows": rows})
    print(format_rows(rows, machine))
    return 0


def _memory(args, device: str, machine: str) -> int:
    from newton_servo.tools import memory  # noqa: PLC0415 (defers newton and rsl-rl)

    counts = args.counts or (memory.CUDA_COUNTS if device.startswith("cuda") else memory.CPU_COUNTS)
    print(f"[newton-servo] training memory on {device}: {machine}", flush=True)
    rows = []
    for n in counts:
        rows.append(memory.measure(n, device))
        print(f"[newton-servo] {n:,} envs: host peak {rows[-1]['host_peak'] / 2**20:,.0f} MB", flush=True)
    if args.json:
        atomic_write_json(args.json, {"machine": machine, "device": device, "python": platform.python_version(),
                                      "rows": rows})
    print(memory.format_rows(rows, machine))
    return 0


def _train(args, device: str, machine: str) -> int:
    from newton_servo.tools.train_bench import format_train_rows, run_train_bench  # noqa: PLC0415

    print(f"[newton-servo] training iterations on {device}: {machine}", flush=True)
    rows = run_train_bench(device, counts=args.counts, iterations=args.iterations, min_s=args.seconds,
                           progress=lambda s: print(s, flush=True), rollout_graph=args.rollout_graph,
                           threads=args.threads, cpu_graphs=args.cpu_graphs, repeats=args.repeats,
                           fused={"on": (True,), "off": (False,), "both": (False, True)}[args.fused_losses])
    if args.json:
        atomic_write_json(args.json, {"machine": machine, "device": device, "python": platform.python_version(),
                                      "rows": rows})
    print(format_train_rows(rows, machine))
    if args.profile_update:
        from newton_servo.tools.train_bench import profile_update  # noqa: PLC0415

        print(f"\nmachine: {machine}\n" + profile_update(device, rows[0]["num_envs"],
                                                        fused=args.fused_losses == "on"))
    return 0


def _kernels(args, device: str, machine: str) -> int:
    from newton_servo.tools.kernel_times import format_kernel_times, time_kernels  # noqa: PLC0415 (defers newton)

    results = []
    for n in args.counts or ((4096, 262144) if device.startswith("cuda") else (1024, 4096)):
        for blob in args.blob:
            print(f"[newton-servo] kernel times at {n:,} envs, blob {blob} on {device}", flush=True)
            results.append(time_kernels(n, device, blob=blob, realism=args.realism[0]))
            print(format_kernel_times(results[-1], machine) + "\n", flush=True)
    if args.json:
        atomic_write_json(args.json, {"machine": machine, "device": device, "python": platform.python_version(),
                                      "results": results})
    return 0


def _diff(args, device: str, machine: str) -> int:
    from newton_servo.tools.diff_bench import format_diff_rows, run_diff_bench  # noqa: PLC0415 (defers newton)

    print(f"[newton-servo] {args.algorithm} training windows on {device}: {machine}", flush=True)
    graphs = {"on": (True,), "off": (False,), "both": (False, True)}[args.window_graph]
    rows = run_diff_bench(device, counts=args.counts, algorithm=args.algorithm, iterations=args.iterations,
                          graphs=graphs, overrides=parse_overrides([], args.config),
                          progress=lambda s: print(s, flush=True))
    if args.json:
        atomic_write_json(args.json, {"machine": machine, "device": device, "python": platform.python_version(),
                                      "config": args.config, "rows": rows})
    print(format_diff_rows(rows, machine))
    return 0


def _sb3(args, machine: str) -> int:
    from newton_servo.tools.sb3_bench import format_sb3_rows, run_sb3_bench  # noqa: PLC0415 (the sb3 extra)

    rows = run_sb3_bench(num_envs=(args.counts or [1024])[0], updates=args.iterations // 2 or 1,
                         progress=lambda s: print(s, flush=True))
    if args.json:
        atomic_write_json(args.json, {"machine": machine, "device": "cpu", "python": platform.python_version(),
                                      "rows": rows})
    print(format_sb3_rows(rows, machine))
    return 0


def entry() -> int:
    return run_main(main)
