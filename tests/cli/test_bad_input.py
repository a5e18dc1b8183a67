"""Every entry point refuses bad input with one line naming the problem, exit status 2, nothing written."""

from __future__ import annotations

import hashlib
import pathlib
import subprocess
import sys

import pytest
import torch

from newton_servo.cli import edit_scene as cli_scene
from newton_servo.cli import evaluate as cli_evaluate
from newton_servo.cli import replay as cli_replay
from newton_servo.cli import train as cli_train
from newton_servo.cli import run_main
from newton_servo.sim.scene import SceneSpec, author_scene


def snapshot(root: pathlib.Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in root.rglob("*") if p.is_file()}


def call(main, argv, capsys) -> tuple[int, str]:
    try:
        code = run_main(main, argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err
    return code, err


@pytest.fixture()
def work(tmp_path):
    scene = tmp_path / "scene.usda"
    author_scene(SceneSpec(), scene)
    (tmp_path / "notusd.usda").write_text("hello, not a scene")
    (tmp_path / "corrupt.pt").write_bytes(b"\x80\x04not a checkpoint at all")
    (tmp_path / "bad.json").write_text("{not json")
    from pxr import Usd

    stage = Usd.Stage.CreateNew(str(tmp_path / "foreign.usda"))
    stage.DefinePrim("/Something", "Xform")
    stage.GetRootLayer().Save()
    run = tmp_path / "existing_run"
    run.mkdir()
    (run / "config.json").write_text('{"train": {}}')
    (tmp_path / "gains2d.json").write_text('{"classical2d": {"gains": {"kp_u": 1.0}}}')
    (tmp_path / "gains_text.json").write_text('{"classical3d": {"gains": {"kp_u": "abc"}}}')
    return tmp_path


TRAIN_CASES = [
    (["--num-envs", "0"], "positive integer"),
    (["--num-envs", "-4"], "positive integer"),
    (["--frobnicate"], "unrecognized arguments"),
    (["--iterations", "two"], "positive integer"),
    (["--scene", "{w}/missing.usda"], "file not found"),
    (["--scene", "{w}/notusd.usda"], "cannot read"),
    (["--scene", "{w}/foreign.usda"], "no drone prim"),
    (["--set", "env.reward.weigth_center=5"], "unknown config field 'env.reward.weigth_center'"),
    (["--set", "env.conditions.cue_noise_std=-0.5"], "cue_noise_std must be >= 0"),
    (["--set", "env.num_envs"], "expects key=value"),
    (["--config", "{w}/bad.json"], "not valid JSON"),
    (["--run-dir", "{w}/existing_run"], "already holds a run"),
    (["--resume"], "--resume needs --run-dir"),
    (["--resume", "--run-dir", "{w}/nothing_here"], "no run to resume"),
    pytest.param(["--device", "cuda:0"], "no CUDA device",
                 marks=pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")),
    (["--curriculum", "reverse"], "invalid choice"),
    (["--algorithm", "apg", "--realism", "crazyflie", "--set", "env.randomization.focal_scale=[0.9,1.1]",
      "--run-dir", "{w}/apg"], "does not carry randomization.focal_scale"),
    (["--algorithm", "shac", "--obs", "memory", "--run-dir", "{w}/apg"], "(--obs full)"),
    (["--algorithm", "sac"], "invalid choice"),
]

EVAL_CASES = [
    (["--policy", "classical3d", "--focal-scale", "0"], "positive number"),
    (["--policy", "classical3d", "--focal-scale", "-1.2"], "positive number"),
    (["--policy", "classical3d", "--level", "-0.2"], "non-negative number"),
    (["--policy", "classical3d", "--perturb", "dropout", "--level", "1.5"], "dropout probability"),
    (["--policy", "classical3d", "--episodes", "0"], "positive integer"),
    (["--policy", "{w}/missing.pt"], "no such checkpoint"),
    (["--policy", "{w}/corrupt.pt"], "corrupt or unreadable"),
    (["--policy", "{w}/existing_run"], "holds no checkpoint"),
    (["--policy", "classical3d", "--json", "{w}/no_dir/out.json"], "does not exist"),
    (["--policy", "classical3d", "--scene", "{w}/foreign.usda", "--episodes", "2", "--runs", "1"], "no drone prim"),
    (["--policy", "pid"], "no such checkpoint or controller"),
    (["--policy", "classical3d", "--gains", "{w}/gains2d.json"], "holds no gains for classical3d"),
    (["--policy", "classical3d", "--gains", "{w}/gains_text.json"], "must map each gain to a number"),
    (["--policy", "classical3d", "--rerun", "{w}/bad.json"], "is a file"),
]

SCENE_CASES = [
    (["set", "{w}/scene.usda", "target.size=-0.2"], "must be positive"),
    (["set", "{w}/scene.usda", "target.color=mauve"], "unknown colour 'mauve'"),
    (["set", "{w}/scene.usda", "camera.focal_length=0"], "must be positive"),
    (["set", "{w}/scene.usda", "camera.resolution=64x0"], "positive integers"),
    (["set", "{w}/scene.usda", "vehicle.thrust_to_weight=0.8"], "exceed 1"),
    (["set", "{w}/scene.usda", "target.colour=red"], "cannot edit 'target.colour'"),
    (["set", "{w}/missing.usda", "target.size=0.3"], "file not found"),
    (["set", "{w}/foreign.usda", "target.size=0.3"], "no drone prim"),
    (["remove-distractor", "{w}/scene.usda", "--name", "Ghost"], "no distractor /World/Distractors/Ghost"),
    (["add-distractor", "{w}/scene.usda", "--name", "Box", "--size", "-1"], "must be positive"),
    (["add-distractor", "{w}/scene.usda", "--name", "Box", "--color", "plaid"], "unknown colour"),
    (["create", "{w}/scene.usda"], "exists; pass --force"),
    (["set", "{w}/scene.usda", "target.color=grey"], "not chromatic enough"),
    (["set", "{w}/scene.usda", "target.size=0.3", "--out", "{w}/no_dir/new.usda"], "does not exist"),
]


def _check(main, argv, needle, work, capsys):
    before = snapshot(work)
    code, err = call(main, [a.format(w=work) for a in argv], capsys)
    assert code == 2, err
    assert needle in err, err
    assert "Traceback" not in err
    assert len([ln for ln in err.strip().splitlines() if not ln.startswith(("Warp", "usage:"))]) == 1, err
    assert snapshot(work) == before


@pytest.mark.parametrize("argv,needle", TRAIN_CASES)
def test_train_refuses(argv, needle, work, capsys):
    _check(cli_train.main, argv, needle, work, capsys)


@pytest.mark.parametrize("argv,needle", EVAL_CASES)
def test_evaluate_refuses(argv, needle, work, capsys):
    _check(cli_evaluate.main, argv, needle, work, capsys)


@pytest.mark.parametrize("argv,needle", SCENE_CASES)
def test_edit_scene_refuses(argv, needle, work, capsys):
    _check(cli_scene.main, argv, needle, work, capsys)


def test_replay_refuses_a_file_that_is_not_a_recording(work, capsys):
    _check(cli_replay.main, ["{w}/notusd.usda", "--summary"], "not a readable Rerun recording", work, capsys)


def test_real_exit_status_from_a_script(work, repo_root):
    r = subprocess.run([sys.executable, "scripts/evaluate.py", "--policy", "classical3d", "--focal-scale", "0"],
                       cwd=repo_root, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--focal-scale" in r.stderr and "Traceback" not in r.stderr
