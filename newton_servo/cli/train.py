"""`scripts/train.py`: train a policy, then evaluate it on the hard static setting.

With no arguments this is the README's main job: a Visual-curriculum policy on the default scene, on
the GPU when there is one and otherwise on the CPU, sized to finish on a 2-core CPU in 10 minutes,
then 5 runs x 200 episodes of evaluation printed as a table.
"""

from __future__ import annotations

import pathlib

from newton_servo.cli import (
    EXIT_PARTIAL,
    ArgumentParser,
    existing_file,
    non_negative_int,
    parse_overrides,
    positive_int,
    run_main,
)
from newton_servo.config import (
    CPU_NUM_ENVS,
    GPU_NUM_ENVS,
    ConfigError,
    CurriculumKind,
    ObsVariant,
    PerceptionMode,
    choices,
    default_num_envs,
    flatten_overrides,
)
from newton_servo.config.presets import PRESETS
from newton_servo.devices import rank_device, resolve_device
from newton_servo.rl.train_config import ALGORITHMS, default_run_dir, make_train_config, resume_config

MAIN_JOB_BUDGET = 12_000_000
"""Env-steps of the default run on a CPU: about 5.5 minutes of training on 2 cores (measured, README)."""
GPU_MAIN_JOB_BUDGET = 40_000_000
"""Env-steps of the default run on a GPU: about 20 s of training on one H100 (measured, README)."""
APG_NUM_ENVS = 512
"""Environments of an `--algorithm apg` run (its batch of windows on the tape)."""
APG_BUDGET = APG_NUM_ENVS * 64 * 180
"""Env-steps of an `--algorithm apg` run: 180 windows of 64 steps, about a minute on the 2-core CPU (README)."""


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="train.py", description=__doc__.splitlines()[0])
    p.add_argument("--algorithm", choices=ALGORITHMS, default="ppo",
                   help="ppo (rsl-rl, default), apg (analytic policy gradients through the differentiable "
                        "simulation) or shac (APG with a critic at each window's end): the final task, under --realism "
                        f"where the differentiable model carries it; default {APG_NUM_ENVS} envs and "
                        f"{APG_BUDGET:,} env-steps; apg.* fields with --set")
    p.add_argument("--curriculum", choices=choices(CurriculumKind), default="visual")
    p.add_argument("--obs", choices=choices(ObsVariant), default="full")
    p.add_argument("--num-envs", type=positive_int, help=f"default {CPU_NUM_ENVS} on CPU, {GPU_NUM_ENVS} on GPU")
    p.add_argument("--budget", type=positive_int, default=None,
                   help=f"training budget in env-steps (default {MAIN_JOB_BUDGET:,} on CPU, {GPU_MAIN_JOB_BUDGET:,} on GPU); "
                        "sets the iterations")
    p.add_argument("--iterations", type=positive_int, help="PPO iterations (overrides --budget)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--device", help="auto (default), cpu, cuda or cuda:N; with --resume, the device to go on on "
                                    "(default: the run's own)")
    p.add_argument("--perception", choices=choices(PerceptionMode), default="rasterised")
    p.add_argument("--scene", type=existing_file, help="USD scene (default scenes/servo.usda, or the preset's)")
    p.add_argument("--realism", choices=list(PRESETS), default="ideal",
                   help="flight realism preset: ideal (SPEC 3's vehicle, default) or crazyflie (rotors, lag, latency, "
                        "camera rate, sensor noise, drag, wind); --set overrides any of its fields")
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


def resolve_config(args):
    """The TrainConfig the arguments ask for (a new run)."""
    device = rank_device(resolve_device(args.device))
    apg = args.algorithm in ("apg", "shac")
    default = GPU_MAIN_JOB_BUDGET if device.startswith("cuda") else MAIN_JOB_BUDGET
    budget = args.budget or (APG_BUDGET if apg else default)
    num_envs = args.num_envs or (APG_NUM_ENVS if apg else default_num_envs(device))
    # the config file, then the explicit flags (--num-envs, --iterations, --save-interval), then --set: the later wins
    overrides = {"algorithm": args.algorithm, **flatten_overrides(parse_overrides([], args.config))}
    flags = {"env.num_envs": args.num_envs, "iterations": args.iterations, "save_interval": args.save_interval}
    overrides.update({k: v for k, v in flags.items() if v})
    overrides.update(flatten_overrides(parse_overrides(args.set, None)))
    return make_train_config(device, num_envs, budget, args.curriculum, args.obs, args.perception, args.seed,
                             args.scene, overrides=overrides, realism=args.realism)


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    from newton_servo.evaluation.jobs import evaluate_trained_run  # noqa: PLC0415 (defers newton and rsl-rl)
    from newton_servo.evaluation.recording import TrainingRecorder  # noqa: PLC0415 (defers newton)
    from newton_servo.evaluation.tables import format_table  # noqa: PLC0415 (defers newton, through the protocol)
    from newton_servo.rl.train import train_job  # noqa: PLC0415 (defers newton and rsl-rl)

    if args.resume:
        if not args.run_dir:
            raise ConfigError("--resume needs --run-dir (the run to continue)")
        if args.set or args.config:
            raise ConfigError("--resume continues a run with its saved config; drop --set and --config")
        cfg = resume_config(args.run_dir, args.device)
    else:
        cfg = resolve_config(args)
    run_dir = pathlib.Path(args.run_dir) if args.run_dir else default_run_dir(cfg)
    if cfg.algorithm in ("apg", "shac"):
        return _train_apg(cfg, run_dir, args)
    hooks = [TrainingRecorder(run_dir / "recordings", args.record_every)] if args.record_every > 0 else []
    result = train_job(cfg, run_dir, resume=args.resume, print_every=args.print_every, hooks=hooks)
    if result.rank != 0:
        return 0
    if not result.finished:
        return EXIT_PARTIAL
    if args.eval_episodes > 0:
        evaluation = evaluate_trained_run(run_dir, cfg.env, cfg.curriculum.kind, args.eval_episodes, args.eval_runs)
        print(format_table({f"{cfg.curriculum.kind} PPO ({cfg.env.obs})": evaluation}))
    return 0


def _train_apg(cfg, run_dir: pathlib.Path, args) -> int:
    """`--algorithm apg`: train (`newton_servo.rl.apg`), then the same hard-static evaluation as PPO's."""
    from newton_servo.evaluation.jobs import evaluate_trained_run  # noqa: PLC0415 (defers newton and rsl-rl)
    from newton_servo.evaluation.tables import format_table  # noqa: PLC0415
    from newton_servo.rl.apg import train_apg  # noqa: PLC0415 (defers warp and newton)

    if args.resume:
        raise ConfigError("--algorithm apg runs are short and not resumable; start a new --run-dir")
    print(f"[newton-servo] {cfg.algorithm.upper()}, {cfg.env.num_envs} envs on {cfg.env.device}, windows of "
          f"{cfg.apg.horizon} steps, {cfg.total_iterations} iterations ({cfg.env_steps_total():,} env-steps) -> {run_dir}", flush=True)
    if cfg.apg.attempts_time_s > 0.0:
        from newton_servo.evaluation.apg_attempts import train_apg_attempts  # noqa: PLC0415 (defers newton)

        res = train_apg_attempts(cfg, run_dir, print_every=args.print_every)
        print(f"[newton-servo] trained in {res.train_wall_s:.1f} s ({len(res.attempts)} attempts, attempt "
              f"{res.chosen} chosen; {res.env_steps:,} env-steps of training and {res.validation_env_steps:,} of "
              f"validation); policy exported to {run_dir}/policy.onnx", flush=True)
    else:
        result = train_apg(cfg, run_dir, print_every=args.print_every)
        print(f"[newton-servo] trained in {result.train_wall_s:.1f} s ({result.iterations} iterations, "
              f"{result.env_steps:,} env-steps); policy exported to {run_dir}/policy.onnx", flush=True)
    if args.eval_episodes > 0:
        label = cfg.algorithm.upper()
        evaluation = evaluate_trained_run(run_dir, cfg.env, label, args.eval_episodes, args.eval_runs)
        print(format_table({f"{label} (full)": evaluation}))
    return 0


def entry() -> int:
    return run_main(main)
