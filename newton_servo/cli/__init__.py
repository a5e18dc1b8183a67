"""Command-line front ends of the jobs, one module per entry point (the scripts in scripts/ only call these), and
what they share: the parser, the exit statuses, argument types, config overrides, the study-like jobs' arguments.

The CLIs only parse and print; every job is a function of the package with plain arguments. Every entry point checks
its arguments and files before it starts work; a user error prints one line that names the problem and exits with
status 2, without a traceback, and writes nothing. Heavy modules (newton, rsl-rl) are imported after parsing.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
from collections.abc import Callable

from newton_servo.config import CPU_NUM_ENVS, GPU_NUM_ENVS, ConfigError, apply_overrides, flatten_overrides
from newton_servo.devices import resolve_device
from newton_servo.rl.train_config import TrainConfig
from newton_servo.runio import EXIT_PARTIAL, RunError
from newton_servo.sim.scene import SceneError
from newton_servo.study.cluster import RayConfig

__all__ = ["EXIT_PARTIAL", "ArgumentParser", "run_main", "parse_overrides"]

USER_ERRORS = (ConfigError, SceneError, RunError, FileNotFoundError, PermissionError, IsADirectoryError)


class ArgumentParser(argparse.ArgumentParser):
    """argparse with a one-line error and exit status 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def run_main(main: Callable[[list[str]], int | None], argv: list[str] | None = None) -> int:
    """Call `main`, turning user errors into one line on stderr and exit status 2."""
    try:
        return int(main(sys.argv[1:] if argv is None else argv) or 0)
    except USER_ERRORS as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def _number(cast, name: str, strict: bool):
    """An argparse type: `cast` the text and require it > 0 (`strict`) or >= 0, and finite."""
    bound = "positive" if strict else "non-negative"

    def parse(text: str):
        try:
            value = cast(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {bound} {name}, got '{text}'") from None
        if not (value > 0 if strict else value >= 0) or value == float("inf"):
            raise argparse.ArgumentTypeError(f"expected a {bound} {name}, got {value}")
        return value

    return parse


positive_int = _number(int, "integer", strict=True)
non_negative_int = _number(int, "integer", strict=False)
positive_float = _number(float, "number", strict=True)
non_negative_float = _number(float, "number", strict=False)


def existing_file(text: str) -> str:
    path = pathlib.Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"file not found: {text}")
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"not a file: {text}")
    try:
        with path.open("rb") as f:
            f.read(1)
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot read {text}: {exc.strerror}") from None
    return text


def parse_overrides(pairs: list[str], config_file: str | None) -> dict:
    """`--config FILE` (JSON, nested or dotted keys) then `--set key=value` pairs (values as JSON when they parse)."""
    out: dict = {}
    if config_file:
        try:
            data = json.loads(pathlib.Path(config_file).read_text())
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{config_file} is not valid JSON ({exc.msg}, line {exc.lineno})") from None
        if not isinstance(data, dict):
            raise ConfigError(f"{config_file} must hold a JSON object of config fields")
        out.update(data)
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set expects key=value, got '{pair}'")
        out[key.strip()] = value.strip()
    return out


def add_part_arguments(p: ArgumentParser, d, outputs: str, saved: str) -> None:
    """The arguments that the study and the budget sweep share: seeds, sizes, device, runs at once, the output
    folder, parts (--stop-after) and --report-only (rewriting `outputs`; `saved` default to the folder's). `d` is
    the command's default config."""
    p.add_argument("--seeds", type=positive_int, default=None, help=f"training seeds (default {d.seeds}; with "
                   "--report-only, those of the runs in --out)")
    p.add_argument("--num-envs", type=positive_int, default=None,
                   help=f"training environments ({CPU_NUM_ENVS} CPU, {GPU_NUM_ENVS} GPU)")
    p.add_argument("--episodes", type=positive_int, default=None,
                   help=f"episodes per evaluation run (default {d.episodes}; with --report-only, those of the "
                        "evaluations)")
    p.add_argument("--device", default="auto")
    p.add_argument("--jobs", type=positive_int, default=None,
                   help=f"training runs at once (default 1 CPU, {GPU_JOBS} GPU)")
    p.add_argument("--out", default=d.out)
    p.add_argument("--stop-after", type=positive_float, default=None, metavar="MIN",
                   help="start no new training run or evaluation after MIN minutes (those running finish) and exit "
                        f"with status {EXIT_PARTIAL}; the same command again continues. For time-limited slots")
    p.add_argument("--report-only", action="store_true",
                   help=f"rewrite {outputs} in --out from its files, training and evaluating nothing (no GPU needed); "
                        f"{saved} default to its runs'")
    p.add_argument("--config", type=existing_file,
                   help="JSON of TrainConfig fields every training run is made with (a recipe; nested or dotted keys), "
                        "e.g. configs/recipe_study_2026-12-15.json for the committed study's")


def run_overrides(config_file: str | None) -> tuple[tuple[str, object], ...]:
    """The training runs' overrides from `--config` as sorted (dotted field, value) pairs, checked now (ConfigError
    for an unknown field or a value of the wrong type)."""
    overrides = flatten_overrides(parse_overrides([], config_file))
    apply_overrides(TrainConfig(), overrides)
    return tuple(sorted(overrides.items()))


GPU_JOBS = 8
"""Training runs at once on one GPU (the study's and the sweep's default there)."""


def add_ray_arguments(p: ArgumentParser) -> None:
    """--ray and its task settings (`newton_servo.study.cluster`)."""
    d = RayConfig()
    g = p.add_argument_group("on a Ray cluster (pip install -e \".[cluster]\"; README: 'Running on a Ray cluster')")
    g.add_argument("--ray", metavar="ADDRESS", default=None,
                   help="run every training run and evaluation as a task on the Ray cluster at ADDRESS: 'auto' (the "
                        "one this machine joined with `ray start`), HOST:PORT, or 'local' (one of this machine's "
                        "cores, started for the call); --jobs and --gpus then do not apply")
    g.add_argument("--ray-gpus-per-task", type=positive_float, default=d.gpus_per_task, metavar="F",
                   help=f"GPU fraction each task of a GPU study asks for (default {d.gpus_per_task:g})")
    g.add_argument("--ray-cpus-per-task", type=positive_float, default=d.cpus_per_task, metavar="N",
                   help=f"CPU cores each task asks for, and its torch threads (default {d.cpus_per_task:g})")
    g.add_argument("--ray-retries", type=int, default=d.retries, metavar="K",
                   help=f"times a task that dies (node lost, process killed) is started again, a training run from "
                        f"its newest checkpoint (default {d.retries})")


def ray_config(args) -> RayConfig | None:
    """The RayConfig of `add_ray_arguments`' arguments; None without --ray."""
    if args.ray is None:
        return None
    return RayConfig(address=args.ray, gpus_per_task=args.ray_gpus_per_task, cpus_per_task=args.ray_cpus_per_task,
                     retries=args.ray_retries)


def study_device(args) -> str:
    """The study's device: --device resolved on this machine, except a CUDA device with --ray, which the cluster's
    GPU nodes have (checked when the study connects), not necessarily the driver's."""
    if args.ray is not None and args.device.startswith("cuda"):
        return "cuda"
    return resolve_device(args.device)


def print_left(left, stop_after: float | None) -> int:
    """Say what a part that stopped early left to do (a `Left`), and return the exit status for it."""
    why = f"after {stop_after:g} min" if left.why == "time" else "on a signal"
    print(f"[newton-servo] stopped {why}: {left.train} training runs and {left.eval} evaluations left; "
          "run the same command again to continue")
    return EXIT_PARTIAL
