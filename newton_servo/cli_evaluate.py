"""`scripts/evaluate.py`: the evaluation protocol for a checkpoint or a classical controller."""

from __future__ import annotations

import dataclasses
import pathlib

from newton_servo.cli import (
    ArgumentParser, existing_file, non_negative_float, non_negative_int, positive_float, positive_int, run_main,
)
from newton_servo.config import ConditionsConfig, ConfigError, EnvConfig, SceneConfig, TaskParams, from_dict, replace

PERTURB = ("none", "action", "visual", "dropout")


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="evaluate.py", description="Evaluate a policy or a classical servo controller (SPEC 4, 7).")
    p.add_argument("--policy", required=True, help="a checkpoint (model_<it>.pt or a run directory), classical2d or classical3d")
    p.add_argument("--episodes", type=positive_int, default=200, help="episodes per run (default 200)")
    p.add_argument("--runs", type=positive_int, default=5, help="runs, each with its own seed (default 5)")
    p.add_argument("--seed", type=non_negative_int, default=0,
                   help="seed of the first run (the classical gains were tuned on reset seeds below 100 and 10,000; "
                        "the study evaluates controllers from seed 2000 and policies from 1000)")
    p.add_argument("--motion", choices=["static", "lateral", "helix"], default="static")
    p.add_argument("--perturb", choices=PERTURB, default="none")
    p.add_argument("--level", type=non_negative_float, default=0.2, help="noise std or dropout probability (default 0.2)")
    p.add_argument("--focal-scale", type=positive_float, default=1.0)
    p.add_argument("--obs", choices=["full", "no_depth", "no_proprio", "state_only"],
                   help="observation variant (a checkpoint's own is used when omitted)")
    p.add_argument("--scene", type=existing_file, help="USD scene (a checkpoint remembers its own)")
    p.add_argument("--perception", choices=["rasterised", "raytraced"])
    p.add_argument("--device", default="auto")
    p.add_argument("--gains", type=existing_file, help="gains file for a classical controller")
    p.add_argument("--json", help="write the result here")
    p.add_argument("--rerun", help="record the first episodes of the first run as .rrd files in this directory")
    p.add_argument("--rerun-episodes", type=positive_int, default=3)
    p.add_argument("--rerun-live", action="store_true", help="also stream the recording to a running Rerun viewer")
    p.add_argument("--quiet", action="store_true", help="no per-run progress lines")
    return p


def conditions_from_args(args) -> ConditionsConfig:
    if args.perturb == "dropout" and args.level > 1.0:
        raise ConfigError(f"--level is a dropout probability for --perturb dropout and must be <= 1, got {args.level}")
    c = ConditionsConfig(motion=args.motion, focal_scale=args.focal_scale)
    if args.perturb == "action":
        c = dataclasses.replace(c, action_noise_std=args.level)
    elif args.perturb == "visual":
        c = dataclasses.replace(c, cue_noise_std=args.level)
    elif args.perturb == "dropout":
        c = dataclasses.replace(c, cue_dropout_prob=args.level)
    return c


def resolve_checkpoint(text: str) -> pathlib.Path:
    from newton_servo.runio import RunError, list_checkpoints  # noqa: PLC0415

    path = pathlib.Path(text)
    if path.is_dir():
        found = list_checkpoints(path)
        if not found:
            raise RunError(f"{path} holds no checkpoint (model_<iteration>.pt)")
        return found[0][1]
    if not path.exists():
        raise RunError(f"--policy: no such checkpoint or controller: {text} (use a checkpoint, classical2d or classical3d)")
    return path


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    from newton_servo.agents import CLASSICAL, PolicyAgent, load_gains, make_classical  # noqa: PLC0415
    from newton_servo.evaluate import EvalConfig, evaluate_agent, format_table  # noqa: PLC0415
    from newton_servo.runio import atomic_write_json  # noqa: PLC0415
    from newton_servo.train import resolve_device  # noqa: PLC0415

    device = resolve_device(args.device)
    conditions = conditions_from_args(args)
    if args.json:
        out = pathlib.Path(args.json)
        if out.is_dir():
            raise ConfigError(f"--json {args.json} is a directory")
        if not out.parent.exists():
            raise ConfigError(f"--json: directory {out.parent} does not exist")
    if args.rerun and pathlib.Path(args.rerun).exists() and not pathlib.Path(args.rerun).is_dir():
        raise ConfigError(f"--rerun {args.rerun} is a file; give a directory for the recordings")
    task = TaskParams()
    if args.policy in CLASSICAL:
        env_cfg = EnvConfig(device=device, obs=args.obs or "full")
        gains = load_gains(args.policy, args.gains)
        make_agent = lambda env: make_classical(args.policy, env, gains)  # noqa: E731
        label = args.policy
    else:
        agent = PolicyAgent(resolve_checkpoint(args.policy), device)
        env_cfg = from_dict(EnvConfig, agent.meta["train"]["env"])
        if args.obs:
            agent.check_obs(args.obs)
        env_cfg = replace(env_cfg, device=device, obs=agent.obs)
        final = agent.meta["train"].get("curriculum", {}).get("final")
        trained = from_dict(TaskParams, final) if final is not None else task
        if trained != task:  # trained to another final task than SPEC's
            task = trained
            print(f"[newton-servo] evaluating on the final task this policy was trained to: {final}", flush=True)
        make_agent = lambda env: agent  # noqa: E731
        label = agent.name
    if args.scene:
        env_cfg = dataclasses.replace(env_cfg, scene=SceneConfig(usd_path=str(pathlib.Path(args.scene).resolve())))
    if args.perception:
        env_cfg = replace(env_cfg, **{"perception.mode": args.perception})
    ecfg = EvalConfig(episodes=args.episodes, runs=args.runs, seed=args.seed, conditions=conditions, task=task)
    if not args.quiet:
        print(f"[newton-servo] {label}: {ecfg.runs} runs x {ecfg.episodes} episodes, motion {args.motion}, "
              f"perturbation {args.perturb} (level {args.level}), focal scale {args.focal_scale}, on {device}", flush=True)
    recorder = None
    if args.rerun:
        from newton_servo.recording import EpisodeRecorder  # noqa: PLC0415

        recorder = EpisodeRecorder(args.rerun, episodes=args.rerun_episodes, live=args.rerun_live)
    result = evaluate_agent(make_agent, env_cfg, ecfg, label=label, progress=not args.quiet, recorder=recorder)
    print(format_table({label: result}))
    if args.json:
        atomic_write_json(args.json, result)
        print(f"[newton-servo] wrote {args.json}")
    if recorder is not None:
        print(f"[newton-servo] recorded {len(recorder.files)} episodes: " + ", ".join(str(f) for f in recorder.files))
    return 0


def entry() -> int:
    return run_main(main)
