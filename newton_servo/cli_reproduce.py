"""`scripts/reproduce.py`: the whole study of SPEC 7, resumable, into --out (default results/)."""

from __future__ import annotations

from newton_servo.cli import EXIT_PARTIAL, ArgumentParser, positive_float, positive_int, run_main

CPU_BUDGET = 4_000_000
"""Env-steps per training run on a CPU: the committed study (35 runs in 68 min on 2 cores)."""
GPU_BUDGET = 40_000_000
"""Env-steps per training run on a GPU: the GPU main job's budget (about 21 s of training on an H100)."""


def main(argv: list[str]) -> int:
    from newton_servo.study import StudyConfig  # noqa: PLC0415

    d = StudyConfig()
    p = ArgumentParser(prog="reproduce.py", description="Run the paper's study: trainings, evaluations, tables, "
                                                        "figure and REPORT.md. A finished part is found and skipped.")
    p.add_argument("--budget", type=positive_int, default=None,
                   help=f"env-steps per training run (default {CPU_BUDGET:,} on CPU, {GPU_BUDGET:,} on GPU)")
    p.add_argument("--gpus", type=positive_int, default=1, help="spread the training runs over this many GPUs")
    add_part_arguments(p, d, "the tables, figure and REPORT.md of the finished study", "--budget and --num-envs")
    args = p.parse_args(argv)
    from newton_servo.study import report_only, run_study  # noqa: PLC0415
    from newton_servo.train import resolve_device  # noqa: PLC0415

    if args.report_only:
        budget, num_envs, seeds, episodes = _saved_settings(args.out)
        cfg = StudyConfig(out=args.out, seeds=args.seeds or seeds, budget_env_steps=args.budget or budget,
                          num_envs=args.num_envs or num_envs, episodes=args.episodes or episodes)
        return _print_result(report_only(cfg), cfg)
    device = resolve_device(args.device)
    gpu = device.startswith("cuda")
    cfg = StudyConfig(out=args.out, seeds=args.seeds or d.seeds, device=device,
                      budget_env_steps=args.budget or (GPU_BUDGET if gpu else CPU_BUDGET),
                      num_envs=args.num_envs or (4096 if gpu else 1024), episodes=args.episodes or d.episodes,
                      jobs=args.jobs or (8 * args.gpus if gpu else 1), gpus=args.gpus,
                      stop_after_s=None if args.stop_after is None else 60.0 * args.stop_after)
    result = run_study(cfg)
    return print_left(result["left"], args.stop_after) if "left" in result else _print_result(result, cfg)


def add_part_arguments(p: ArgumentParser, d, outputs: str, saved: str) -> None:
    """The arguments that the study and the budget sweep share: seeds, sizes, device, runs at once, the output
    folder, parts (--stop-after) and --report-only (rewriting `outputs`; `saved` default to the folder's). `d` is
    the command's default config."""
    p.add_argument("--seeds", type=positive_int, default=None, help=f"training seeds (default {d.seeds}; with "
                   "--report-only, those of the runs in --out)")
    p.add_argument("--num-envs", type=positive_int, default=None, help="training environments (1024 CPU, 4096 GPU)")
    p.add_argument("--episodes", type=positive_int, default=None,
                   help=f"episodes per evaluation run (default {d.episodes}; with --report-only, those of the "
                        "evaluations)")
    p.add_argument("--device", default="auto")
    p.add_argument("--jobs", type=positive_int, default=None, help="training runs at once (default 1 CPU, 8 GPU)")
    p.add_argument("--out", default=d.out)
    p.add_argument("--stop-after", type=positive_float, default=None, metavar="MIN",
                   help="start no new training run or evaluation after MIN minutes (those running finish) and exit "
                        f"with status {EXIT_PARTIAL}; the same command again continues. For time-limited slots")
    p.add_argument("--report-only", action="store_true",
                   help=f"rewrite {outputs} in --out from its files, training and evaluating nothing (no GPU needed); "
                        f"{saved} default to its runs'")


def print_left(left: dict, stop_after: float | None) -> int:
    """Say what a part that stopped early left to do, and return the exit status for it."""
    why = f"after {stop_after:g} min" if left.get("why") == "time" else "on a signal"
    print(f"[newton-servo] stopped {why}: {left['train']} training runs and {left['eval']} evaluations left; "
          "run the same command again to continue")
    return EXIT_PARTIAL


def _print_result(result: dict, cfg) -> int:
    print(f"[newton-servo] wrote {len(result['tables'])} tables, training_curves.png and REPORT.md to {cfg.out}")
    for claim, verdict, evidence in result["claims"]:
        print(f"  {verdict:>14}: {claim} -- {evidence}")
    return 0


def _saved_settings(out: str) -> tuple[int, int, int, int]:
    """(budget [env-steps], environments) of the study's first run in `out`, its number of seeds and the episodes of
    that run's static evaluation (RunError if it has no runs or no such evaluation)."""
    import pathlib  # noqa: PLC0415

    from newton_servo.runio import RunError  # noqa: PLC0415
    from newton_servo.study_eval import saved_episodes  # noqa: PLC0415
    from newton_servo.study_jobs import run_name, saved_seeds  # noqa: PLC0415
    from newton_servo.train import load_run_config  # noqa: PLC0415

    run_dir = pathlib.Path(out) / "runs" / run_name("direct", "full", 0)
    if not (run_dir / "config.json").is_file():
        raise RunError(f"{out} has no study runs ({run_dir} is missing): nothing to report")
    saved = load_run_config(run_dir)
    return (saved.budget_env_steps, saved.env.num_envs, saved_seeds(run_dir.parent),
            saved_episodes(pathlib.Path(out), run_dir.name))


def entry() -> int:
    return run_main(main)
