"""newton-servo: vision-guided quadrotor servoing with compact target-centric cues, on Newton and Warp."""

import pathlib as _pathlib

import warp as _wp

__version__ = "0.1.0"

_wp.config.log_level = _wp.LOG_WARNING  # no start-up banner or module-load lines on every command

# The Warp kernels live in the repository's top-level kernels/ folder and import as newton_servo.kernels.
# An install maps them (pyproject's package-dir); a bare source checkout on PYTHONPATH finds them here.
_root = _pathlib.Path(__file__).resolve().parent.parent
if (_root / "kernels" / "__init__.py").is_file() and str(_root) not in __path__:
    __path__.append(str(_root))
