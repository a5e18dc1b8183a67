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


def _register() -> None:
    """`gymnasium.make("NewtonServo-v0")` / `make_vec(...)` (newton_servo.sim.gym_env; nothing heavy imported now).
    Gymnasium is a dependency of the install; a bare checkout on PYTHONPATH without it (a GPU machine's staged
    packages, say) runs everything but the Gymnasium entry points."""
    try:
        import gymnasium  # noqa: PLC0415
    except ImportError:
        return

    if "NewtonServo-v0" not in gymnasium.registry:
        gymnasium.register(id="NewtonServo-v0", entry_point="newton_servo.sim.gym_env:make_env",
                           vector_entry_point="newton_servo.sim.gym_env:make_vector_env")


_register()
