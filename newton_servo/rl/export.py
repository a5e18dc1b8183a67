"""The trained policy as ONNX and TorchScript files, each written atomically."""

from __future__ import annotations

import io
import pathlib
import sys
import tempfile

import onnx

from newton_servo.runio import atomic_export


def export_policy(runner, run_dir) -> None:
    """Final policy as `policy.onnx` and `policy.pt` (TorchScript) in `run_dir` (rsl-rl's exporters are quiet)."""
    run_dir = pathlib.Path(run_dir)
    stdout = sys.stdout
    sys.stdout = io.StringIO()
    try:
        atomic_export(run_dir / "policy.pt", lambda p: runner.export_policy_to_jit(str(p.parent), p.name))
        export_onnx(runner, run_dir / "policy.onnx")
    finally:
        sys.stdout = stdout


def export_onnx(runner, path) -> None:
    """The policy as one self-contained ONNX file, written atomically.

    torch.onnx puts the weights in a side file named after the file it writes (here a temporary name), so
    the model is exported into a scratch folder, read back with its weights, and saved as a single file."""
    path = pathlib.Path(path)
    with tempfile.TemporaryDirectory(dir=path.parent, prefix=".onnx-") as scratch:
        runner.export_policy_to_onnx(scratch, path.name)
        model = onnx.load(str(pathlib.Path(scratch) / path.name))  # with the external weights, now inline
    atomic_export(path, lambda p: onnx.save_model(model, str(p)))
