"""`scripts/grad_check.py`: the tape's gradient against central finite differences over several horizons.

Prints, per horizon, the loss, the norm of d loss / d gains and of d loss / d initial state, and the
largest relative error of the tape against finite differences over the gain components that carry at
least 5% of the gradient's largest component.
"""

from __future__ import annotations

from newton_servo.cli import ArgumentParser, positive_int, run_main
from newton_servo.control.controllers import CONTROLLERS
from newton_servo.runio import atomic_write_json


def main(argv: list[str]) -> int:
    p = ArgumentParser(prog="grad_check.py", description=__doc__.splitlines()[0])
    p.add_argument("--horizons", type=positive_int, nargs="+", default=[10, 50, 150, 500])
    p.add_argument("--num-envs", type=positive_int, default=8)
    p.add_argument("--controller", choices=CONTROLLERS, default=CONTROLLERS[1])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="write the rows here")
    args = p.parse_args(argv)
    from newton_servo.tools.grad_check import grad_check  # noqa: PLC0415 (defers newton: argument errors come fast)

    print("| horizon [steps] | loss | abs(dL/dgains) | abs(dL/dstate0) | max rel. error vs FD | backward [s] |")
    print("|---|---|---|---|---|---|")
    rows = grad_check(args.controller, args.horizons, args.num_envs, args.seed, progress=lambda row: print(
        f"| {row['horizon']} | {row['loss']:.3f} | {row['grad_norm']:.3g} | {row['state_grad_norm']:.3g} | "
        f"{row['max_rel_error']:.2e} | {row['backward_s']:.2f} |", flush=True))
    if args.json:
        atomic_write_json(args.json, {"controller": args.controller, "num_envs": args.num_envs, "rows": rows})
    return 0


def entry() -> int:
    return run_main(main)
