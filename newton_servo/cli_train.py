"""`scripts/train.py`: train a policy, then evaluate it on the hard static setting.

With no arguments this is the README's main job: a Visual-curriculum policy on the default scene, on
the GPU when there is one and otherwise on the CPU, sized to finish on a 2-core CPU in 10 minutes,
then 5 runs x 200 episodes of evaluation printed as a table.
"""

from __future__ import annotations

import dataclasses
import pathlib
import signal

from newton_servo.cli import (
    EXIT_PARTIAL, ArgumentParser, existing_file, non_negative_int, parse_overrides, positive_int, run_main,
)
from newton_servo.config import ConfigError, apply_overrides

CPU_NUM_ENVS = 1024
GPU_NUM_ENVS = 4096
MAIN_JOB_BUDGET = 12_000_000
"""Env-steps of the default run on a CPU: about 5.5 minutes of training on 2 cores (measured, README)."""
GPU_MAIN_JOB_BUDGET = 40_000_000
"""Env-steps of the default run on a GPU: about 20 s of training on one H100 (measured, README)."""


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="train.py", description=__doc__.splitlines()[0])
    p.add_argument("--curriculum", choices=["direct", "visual", "dynamics", "joint"], default="visual")
    p.add_argument("--obs", choices=["full", "no_depth", "no_proprio", "state_only"], default="full")
    p.add_argument("--num-envs", type=positive_int, help=f"default {CPU_NUM_ENVS} on CPU, {GPU_NUM_ENVS} on GPU")
    p.add_argument("--budget", type=positive_int, default=None,
                   help=f"training budget in env-steps (default {MAIN_JOB_BUDGET:,} on CPU, {GPU_MAIN_JOB_BUDGET:,} on GPU); "
                        "sets the iterations")
    p.add_argument("--iterations", type=positive_int, help="PPO iterations (overrides --budget)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--device", help="auto (default), cpu, cuda or cuda:N; with --resume, the device to go on on "
                                    "(default: the run's own)")
    p.add_argument("--perception", choices=["rasterised", "raytraced"], default="rasterised")
    p.add_argument("--scene", type=existing_file, help="USD scene (default scenes/servo.usda)")
    p.add_argument("--run-dir", help="run directory (default logs/servo__<curriculum>-<obs>__<seed>__<time>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --run-dir from its last checkpoint")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any config field, e.g. env.reward.weight_center=5 or ppo.learning_rate=1e-3")
    p.add_argument("--config", type=existing_file, help="JSON file of config overrides (nested or dotted keys)")
    p.add_argument("--save-interval", type=positive_int, help="iterations between checkpoints (default 50)")
    p.add_argument("--eval-episodes", type=non_negative_int, default=200, help="0 skips the evaluation")
    p.add_argument("--eval-runs", type=positive_int, default=5)
    p.add_argument("--print-every", type=positive_int, default=10, help="iterations between progress lines")
    p.add_argument("--record-every", type=non_negative_int, default=0,
                   help="record one environment's episode to Rerun every K iterations (0: never)")
    return p


def resume_device(cfg, asked: str | None) -> str:
    """The device a resumed run goes on on: `asked`, else its own (the device does not change the experiment)."""
    from newton_servo.train import resolve_device  # noqa: PLC0415

    try:
        return resolve_device(asked or cfg.env.device)
    except ConfigError as exc:
        if asked:
            raise
        raise ConfigError(f"{exc}; the run was trained on {cfg.env.device}: pass --device cpu to go on here") from None


def resolve_config(args):
    """The TrainConfig the arguments ask for."""
    from newton_servo.train import TrainConfig, resolve_device  # noqa: PLC0415

    from newton_servo.runner import dist_info  # noqa: PLC0415

    device = resolve_device(args.device)
    world, _, local_rank = dist_info()
    if world > 1 and device.startswith("cuda"):
        device = f"cuda:{local_rank}"  # under torchrun, one GPU per rank
    num_envs = args.num_envs or (GPU_NUM_ENVS if device.startswith("cuda") else CPU_NUM_ENVS)
    default_budget = GPU_MAIN_JOB_BUDGET if device.startswith("cuda") else MAIN_JOB_BUDGET
    overrides = {
        "env.device": device, "env.num_envs": num_envs, "env.obs": args.obs, "env.perception.mode": args.perception,
        "curriculum.kind": args.curriculum, "seed": args.seed, "budget_env_steps": args.budget or default_budget,
    }
    if args.scene:
        overrides["env.scene.usd_path"] = str(pathlib.Path(args.scene).resolve())
    if args.iterations:
        overrides["iterations"] = args.iterations
    if args.save_interval:
        overrides["save_interval"] = args.save_interval
    overrides.update(parse_overrides(args.set, args.config))
    cfg = apply_overrides(TrainConfig(), overrides)
    from newton_servo.config import validate_env_config  # noqa: PLC0415

    validate_env_config(cfg.env)
    return cfg


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    from newton_servo.train import default_run_dir, load_run_config, run_finished, train  # noqa: PLC0415

    if args.resume:
        if not args.run_dir:
            raise ConfigError("--resume needs --run-dir (the run to continue)")
        if args.set or args.config:
            raise ConfigError("--resume continues a run with its saved config; drop --set and --config")
        cfg = load_run_config(args.run_dir)
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, device=resume_device(cfg, args.device)))
    else:
        cfg = resolve_config(args)
    run_dir = pathlib.Path(args.run_dir) if args.run_dir else default_run_dir(cfg)
    print(f"[newton-servo] {cfg.curriculum.kind} curriculum, obs {cfg.env.obs}, {cfg.env.num_envs} envs on "
          f"{cfg.env.device}, {cfg.total_iterations} iterations ({cfg.total_iterations * cfg.steps_per_iteration:,} "
          f"env-steps) -> {run_dir}", flush=True)
    stop = {"runner": None, "asked": False}

    def on_signal(signum, frame):  # finish the iteration, save, stop (a second signal kills)
        signal.signal(signum, signal.SIG_DFL)
        stop["asked"] = True
        if stop["runner"] is not None:
            stop["runner"].stop_requested = True

    def on_runner(runner):  # a signal that came while the runner was being built stops it at once
        stop["runner"] = runner
        runner.stop_requested = stop["asked"]

    previous = signal.signal(signal.SIGTERM, on_signal)
    try:
        runner = train(cfg, run_dir, resume=args.resume, print_every=args.print_every, quiet=True,
                       on_runner=on_runner, record_every=args.record_every)
    finally:  # a caller in this process (reproduce.py, one run at a time) gets its own handling back
        signal.signal(signal.SIGTERM, previous)
    if runner.is_distributed:
        import hashlib  # noqa: PLC0415

        import torch  # noqa: PLC0415

        flat = torch.cat([p.detach().flatten().cpu() for p in runner.alg.get_policy().parameters()])
        print(f"[newton-servo] rank {runner.gpu_global_rank}/{runner.gpu_world_size}: env seed "
              f"{runner.env.cfg.seed}, actor parameters sha256 {hashlib.sha256(flat.numpy().tobytes()).hexdigest()[:16]}",
              flush=True)
        if runner.gpu_global_rank != 0:
            return 0
    if not run_finished(runner):
        print(f"[newton-servo] stopped at iteration {runner.current_learning_iteration} of {runner.total_iterations} "
              f"after {runner.train_wall_s:.1f} s; no policy exported; continue with --resume --run-dir {run_dir}",
              flush=True)
        return EXIT_PARTIAL
    print(f"[newton-servo] trained in {runner.train_wall_s:.1f} s; policy exported to {run_dir}/policy.onnx",
          flush=True)
    if args.eval_episodes > 0:
        from newton_servo.agents import PolicyAgent  # noqa: PLC0415
        from newton_servo.evaluate import EvalConfig, evaluate_agent, format_table  # noqa: PLC0415
        from newton_servo.runio import atomic_write_json, list_checkpoints  # noqa: PLC0415

        checkpoint = list_checkpoints(run_dir)[0][1]
        agent = PolicyAgent(checkpoint, cfg.env.device)
        ecfg = EvalConfig(episodes=args.eval_episodes, runs=args.eval_runs)
        print(f"[newton-servo] evaluating {checkpoint.name} on the hard static setting "
              f"({ecfg.runs} runs x {ecfg.episodes} episodes)", flush=True)
        result = evaluate_agent(lambda env: agent, dataclasses.replace(cfg.env), ecfg, label=cfg.curriculum.kind)
        atomic_write_json(run_dir / "eval_hard_static.json", result)
        print(format_table({f"{cfg.curriculum.kind} PPO ({cfg.env.obs})": result}))
    return 0


def entry() -> int:
    return run_main(main)
