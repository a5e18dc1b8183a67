"""Command-line front ends of the jobs (the scripts in scripts/ only call these).

Every entry point checks its arguments and files before it starts work; a user error prints one line
that names the problem and exits with status 2, without a traceback, and writes nothing.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
from collections.abc import Callable

from newton_servo.config import ConfigError
from newton_servo.runio import RunError
from newton_servo.scene import SceneError

EXIT_PARTIAL = 75
"""Exit status of a job that stopped with work left (EX_TEMPFAIL): the same command (train.py: with --resume)
continues it."""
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
