"""`scripts/grad_check.py`: the tape's gradient against central finite differences over several horizons.

Prints, per horizon, the loss, the norm of d loss / d gains and of d loss / d initial state, and the
largest relative error of the tape against finite differences over the gain components that carry at
least 5% of the gradient's largest component.
"""

from __future__ import annotations

import time

import numpy as np

from newton_servo.cli import ArgumentParser, positive_int, run_main


def main(argv: list[str]) -> int:
    p = ArgumentParser(prog="grad_check.py", description=__doc__.splitlines()[0])
    p.add_argument("--horizons", type=positive_int, nargs="+", default=[10, 50, 150, 500])
    p.add_argument("--num-envs", type=positive_int, default=8)
    p.add_argument("--controller", choices=["classical2d", "classical3d"], default="classical3d")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="write the rows here")
    args = p.parse_args(argv)
    from newton_servo.agents import load_gains  # noqa: PLC0415
    from newton_servo.config import EnvConfig  # noqa: PLC0415
    from newton_servo.diff_rollout import DiffRollout, RolloutConfig  # noqa: PLC0415
    from newton_servo.runio import atomic_write_json  # noqa: PLC0415
    from newton_servo.tuning import gains_to_vector  # noqa: PLC0415

    r = DiffRollout(EnvConfig(), RolloutConfig(num_envs=args.num_envs, horizon=max(args.horizons),
                                               depth_control=args.controller == "classical3d"))
    r.reset(seed=args.seed)
    q0, qd0 = r.states[0].body_q.numpy().copy(), r.states[0].body_qd.numpy().copy()
    g = gains_to_vector(load_gains(args.controller))
    rows = []
    print("| horizon [steps] | loss | abs(dL/dgains) | abs(dL/dstate0) | max rel. error vs FD | backward [s] |")
    print("|---|---|---|---|---|---|")
    for T in args.horizons:
        r.set_initial(q0, qd0)
        t0 = time.time()
        loss, grad, ds = r.gradient(g, T)
        t_grad = time.time() - t0
        errs = []
        for i in np.nonzero(np.abs(grad) >= 0.05 * np.abs(grad).max())[0]:
            eps = 1e-2 * g[i]
            vals = []
            for s in (1, -1):
                x = g.copy()
                x[i] += s * eps
                r.set_initial(q0, qd0)
                vals.append(r.loss_at(x, T))
            fd = (vals[0] - vals[1]) / (2 * eps)
            errs.append(abs(grad[i] - fd) / max(abs(fd), 1e-9))
        state_norm = float(np.sqrt(np.sum(ds["body_q"] ** 2) + np.sum(ds["body_qd"] ** 2)))
        row = {"horizon": T, "loss": loss, "grad_norm": float(np.linalg.norm(grad)), "state_grad_norm": state_norm,
               "max_rel_error": float(max(errs)), "backward_s": t_grad}
        rows.append(row)
        print(f"| {T} | {loss:.3f} | {row['grad_norm']:.3g} | {state_norm:.3g} | {row['max_rel_error']:.2e} | "
              f"{t_grad:.2f} |", flush=True)
    if args.json:
        atomic_write_json(args.json, {"controller": args.controller, "num_envs": args.num_envs, "rows": rows})
    return 0


def entry() -> int:
    return run_main(main)
