"""The architecture: the package's layers are checked by import-linter's contract in pyproject.toml, a planted upward
import breaks it, and only the modules below the subpackages stay at the top of newton_servo/."""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys
import tomllib

import pytest

TOP_LEVEL = {"__init__.py", "runio.py", "devices.py"}
SUBPACKAGES = {"sim", "control", "rl", "deploy", "evaluation", "study", "cli", "tools"}
BOTTOM = {"config"}
"""Subpackages below the modules at the top (the config: its dataclasses by concern)."""


def assemble(repo: pathlib.Path, dest: pathlib.Path) -> pathlib.Path:
    """A copy of the package as an install lays it out (kernels/ inside it, as newton_servo.kernels), with the
    project's pyproject.toml beside it; import-linter reads the files, so the mapped folder must be in place."""
    ignore = shutil.ignore_patterns("__pycache__")
    shutil.copytree(repo / "newton_servo", dest / "newton_servo", ignore=ignore)
    shutil.copytree(repo / "kernels", dest / "newton_servo" / "kernels", ignore=ignore)
    shutil.copy(repo / "pyproject.toml", dest / "pyproject.toml")
    return dest


def lint_imports(tree: pathlib.Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    return subprocess.run([sys.executable, "-c", "import sys; from importlinter.cli import lint_imports_command; "
                           "sys.exit(lint_imports_command())", "--config", "pyproject.toml", "--no-cache"],
                          cwd=tree, env=env, capture_output=True, text=True, timeout=300)


def test_the_layers_contract_holds(repo_root, tmp_path):
    r = lint_imports(assemble(pathlib.Path(repo_root), tmp_path))
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "1 kept, 0 broken" in r.stdout


@pytest.mark.parametrize("module, upward", [
    ("kernels/task.py", "from newton_servo.sim import env as _upward  # noqa"),
    ("sim/model.py", "import newton_servo.rl.train as _upward  # noqa"),
    ("sim/env.py", "def _later():\n    from newton_servo.control import agents  # noqa: PLC0415\n"),
])
def test_an_upward_import_breaks_the_contract(repo_root, tmp_path, module, upward):
    tree = assemble(pathlib.Path(repo_root), tmp_path)
    path = tree / "newton_servo" / module
    path.write_text(path.read_text() + "\n" + upward + "\n")
    r = lint_imports(tree)
    assert r.returncode != 0 and "0 kept, 1 broken" in r.stdout, r.stdout[-3000:]


def test_only_the_shared_modules_stay_at_the_top(repo_root):
    package = pathlib.Path(repo_root) / "newton_servo"
    assert {p.name for p in package.glob("*.py")} == TOP_LEVEL
    assert {p.name for p in package.iterdir() if p.is_dir() and p.name != "__pycache__"} == SUBPACKAGES | BOTTOM
    layers = tomllib.loads((pathlib.Path(repo_root) / "pyproject.toml").read_text())["tool"]["importlinter"]
    named = {name.strip() for layer in layers["contracts"][0]["layers"] for name in layer.split("|")}
    assert named == SUBPACKAGES | BOTTOM | {p[:-3] for p in TOP_LEVEL - {"__init__.py"}} | {"kernels"}


def test_every_subpackage_is_installed(repo_root):
    """pyproject lists the packages by hand (kernels/ is mapped): a subpackage missing there would be missing from
    an install that is not editable."""
    setup = tomllib.loads((pathlib.Path(repo_root) / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert set(setup["packages"]) == {"newton_servo", "newton_servo.kernels"} | {f"newton_servo.{p}" for p in SUBPACKAGES | BOTTOM}


def test_the_package_imports_without_gymnasium():
    """Gymnasium registers NewtonServo-v0 where it is installed; without it (a bare checkout on PYTHONPATH) the package
    still imports, unregistered."""
    code = ("import sys; sys.modules['gymnasium'] = None; import newton_servo, newton_servo.sim.env; "
            "print('gymnasium' in sys.modules and sys.modules['gymnasium'] is None)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().endswith("True")
