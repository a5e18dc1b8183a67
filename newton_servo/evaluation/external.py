"""A policy trained by another RL library, evaluated with the protocol: what examples/ share.

Each example parses `example_arguments`, trains with its library on the vector environment, then hands
`evaluate_and_report` its policy as an `act(obs) -> action` function on numpy batches: the hard static evaluation
(SPEC 4, `--episodes` x `--runs`), one result line, and with `--json` the record `results/examples/` holds.
"""

from __future__ import annotations

import argparse

from newton_servo.config import EnvConfig
from newton_servo.config.presets import with_realism
from newton_servo.control.agents import FunctionAgent
from newton_servo.evaluation.protocol import EvalConfig, evaluate_agent
from newton_servo.runio import atomic_write_json


def example_arguments(description: str, argv: list[str] | None = None) -> argparse.Namespace:
    """The examples' command line: environments, training env-steps, evaluation size, seed, variant, preset."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--num-envs", type=int, default=1024)
    p.add_argument("--steps", type=int, default=4_000_000, help="training env-steps (rounded up to whole updates)")
    p.add_argument("--episodes", type=int, default=200, help="evaluation episodes per run")
    p.add_argument("--runs", type=int, default=1, help="evaluation runs")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--obs", default="full", help="observation variant")
    p.add_argument("--realism", default="ideal", help="flight-realism preset")
    p.add_argument("--json", help="write the result here")
    args = p.parse_args(argv)
    for name in ("num_envs", "steps", "episodes", "runs"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be a positive integer, got {getattr(args, name)}")
    return args


def evaluate_and_report(act, args: argparse.Namespace, library: str, version: str, steps: int,
                        train_wall_s: float) -> dict:
    """Evaluate `act` (numpy observations -> actions in [-1, 1]) on the hard static setting of `args`' variant and
    preset; print one line, write `args.json`; the record."""
    env_cfg = with_realism(EnvConfig(obs=args.obs), args.realism)
    res = evaluate_agent(lambda env: FunctionAgent(act), env_cfg, EvalConfig(episodes=args.episodes, runs=args.runs),
                         label=library, progress=False)
    m = {k: res["metrics"][k]["mean"] for k in ("reward", "success", "survival")}
    record = {"library": library, "version": version, "seed": args.seed, "num_envs": args.num_envs, "steps": steps,
              "obs": args.obs, "realism": args.realism, "episodes": args.episodes, "runs": args.runs,
              "train_wall_s": train_wall_s, "env_steps_per_s": steps / train_wall_s, "metrics": m}
    episodes = f"{args.episodes} episodes" if args.runs == 1 else f"{args.runs} runs x {args.episodes} episodes"
    print(f"{library} PPO: {steps:,} env-steps in {train_wall_s:.1f} s ({steps / train_wall_s:,.0f} env-steps/s); "
          f"reward {m['reward']:.2f}, success {m['success']:.3f}, survival {m['survival']:.3f} ({episodes})")
    if args.json:
        atomic_write_json(args.json, record)
    return record

