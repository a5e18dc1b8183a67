"""Scene edits round-trip through the USD file, and their effect on the cue (the scene is the source of truth)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from conftest import make_env
from newton_servo.config import SceneConfig
from newton_servo.sim.scene import DistractorSpec, SceneSpec, author_scene
from newton_servo.sim.scene_edit import add_distractor, apply_edit, edit_scene, scene_parameters

EDITS = [
    ("target.color", "green", lambda p: p["target"]["color"] == [0.0, 1.0, 0.0]),
    ("target.size", "0.4", lambda p: p["target"]["size_m"] == pytest.approx(0.4)),
    ("target.shape", "box", lambda p: p["target"]["shape"] == "box" and p["target"]["size_m"] == pytest.approx(0.25)),
    ("target.position", "2.5,0.3,1.2", lambda p: p["target"]["position_m"] == pytest.approx([2.5, 0.3, 1.2])),
    ("camera.focal_length", "40", lambda p: p["camera"]["focal_length_mm"] == pytest.approx(40.0)),
    ("camera.resolution", "128x96", lambda p: p["camera"]["resolution_px"] == [128, 96]),
    ("camera.pitch", "15", lambda p: p["camera"]["pitch_deg"] == pytest.approx(15.0, abs=1e-3)),
    ("vehicle.mass", "0.035", lambda p: p["vehicle"]["mass_kg"] == pytest.approx(0.035)),
    ("vehicle.thrust_to_weight", "2.25", lambda p: p["vehicle"]["thrust_to_weight"] == pytest.approx(2.25)),
    ("vehicle.inertia", "2e-5,2e-5,3e-5", lambda p: p["vehicle"]["inertia_kg_m2"] == pytest.approx([2e-5, 2e-5, 3e-5])),
]


@pytest.mark.parametrize("key,value,check", EDITS)
def test_every_edit_round_trips(tmp_path, key, value, check):
    src = tmp_path / "s.usda"
    author_scene(SceneSpec(), src)
    out = tmp_path / "edited.usda"
    edit_scene(src, lambda st: apply_edit(st, key, value), out)
    assert check(scene_parameters(out))
    assert scene_parameters(src)["target"]["color"] == [1.0, 0.0, 0.0]  # --out leaves the source alone


def test_distractors_add_and_remove(tmp_path, repo_root):
    src = tmp_path / "s.usda"
    author_scene(SceneSpec(), src)
    run = lambda *a: subprocess.run([sys.executable, "scripts/edit_scene.py", *a], cwd=repo_root,  # noqa: E731
                                    capture_output=True, text=True, timeout=120)
    r = run("add-distractor", str(src), "--name", "Pillar", "--shape", "sphere", "--size", "0.2",
            "--position", "2,1,1", "--color", "blue")
    assert r.returncode == 0, r.stderr
    d = scene_parameters(src)["distractors"]
    assert d == [{"name": "Pillar", "shape": "sphere", "size_m": pytest.approx(0.2), "color": [0.0, 0.0, 1.0],
                  "position_m": pytest.approx([2.0, 1.0, 1.0])}]
    assert run("show", str(src)).stdout.count("distractor Pillar") == 1
    assert run("remove-distractor", str(src), "--name", "Pillar").returncode == 0
    assert scene_parameters(src)["distractors"] == []
    edit_scene(src, lambda st: apply_edit(st, "target.color", "0,0.8,0.2"))
    assert run("add-distractor", str(src), "--name", "Decoy", "--color", "target").returncode == 0  # same colour
    assert scene_parameters(src)["distractors"][0]["color"] == pytest.approx([0.0, 0.8, 0.2])


def _cue(tmp_path, name, **edits):
    path = tmp_path / name
    author_scene(SceneSpec(), path)
    if edits:
        edit_scene(path, lambda st: [apply_edit(st, k, v) for k, v in edits.items()])
    env = make_env(1, scene=SceneConfig(usd_path=str(path)))
    env.place(np.array([[0.0, 0.0, 1.5]]), np.array([[2.5, -0.5, 1.8]]))
    return env.perception.cue.numpy()[0], env


def test_focal_length_edit_scales_the_cue(tmp_path):
    base, _ = _cue(tmp_path, "a.usda")
    longer, env = _cue(tmp_path, "b.usda", **{"camera.focal_length": "60"})
    assert env.servo.scene.camera.focal_length_mm == 60.0
    # u, v of a pinhole camera scale with the focal length (to pixel rounding)
    assert longer[0] / base[0] == pytest.approx(1.2, rel=0.05) and longer[1] / base[1] == pytest.approx(1.2, rel=0.05)


def test_green_target_with_red_distractor_box(tmp_path):
    path = tmp_path / "g.usda"
    author_scene(SceneSpec(), path)
    edit_scene(path, lambda st: apply_edit(st, "target.color", "green"))
    edit_scene(path, lambda st: add_distractor(st, DistractorSpec(name="RedBox", shape="box", size_m=0.5,
                                                                  position_m=(2.5, 0.8, 1.5), color=(1, 0, 0))))
    env = make_env(2, scene=SceneConfig(usd_path=str(path)))
    env.place(np.tile([0.0, 0.0, 1.5], (2, 1)), np.array([[2.5, -0.6, 1.5], [2.5, -0.2, 1.5]]))
    cue = env.perception.cue.numpy()
    assert (cue[:, 3] == 1.0).all()
    assert cue[0, 0] > cue[1, 0] > 0.0  # follows the green target (to the right), not the red box (left)
