"""`scripts/soak.py`: a long run under random, saturated and non-finite actions with injected divergence."""

from __future__ import annotations

import json

from newton_servo.cli import ArgumentParser, non_negative_int, positive_int, run_main
from newton_servo.config import GPU_NUM_ENVS
from newton_servo.devices import resolve_device
from newton_servo.runio import atomic_write_json


def main(argv: list[str]) -> int:
    p = ArgumentParser(prog="soak.py", description=__doc__.split(":", 1)[1].strip())
    p.add_argument("--env-steps", type=positive_int, default=10_000_000)
    p.add_argument("--num-envs", type=positive_int, default=GPU_NUM_ENVS)
    p.add_argument("--inject-every", type=non_negative_int, default=50, help="steps between injected divergences")
    p.add_argument("--device", default="auto")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="write the report here")
    args = p.parse_args(argv)
    from newton_servo.tools.soak import soak  # noqa: PLC0415 (defers newton: argument errors come fast)

    device = resolve_device(args.device)
    print(f"[newton-servo] soak: {args.env_steps:,} env-steps, {args.num_envs} envs on {device}", flush=True)
    report = soak(args.env_steps, args.num_envs, device, args.seed, args.inject_every,
                  progress=lambda s: print(s, flush=True))
    print(json.dumps(report, indent=2))
    if args.json:
        atomic_write_json(args.json, report)
    ok = report["steps_with_nonfinite_outputs"] == 0 and report["final_state_finite"]
    print("[newton-servo] " + ("no non-finite value reached the observations or rewards" if ok else
                               "NON-FINITE VALUES REACHED THE OUTPUTS"))
    return 0 if ok else 1


def entry() -> int:
    return run_main(main)
