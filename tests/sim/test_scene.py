"""The default USD scene and the errors for scenes that are not ours."""

from __future__ import annotations

import pytest

from newton_servo.config import EnvConfig, SceneConfig, replace
from newton_servo.sim.model import build_servo_model
from newton_servo.sim.scene import SceneError, SceneSpec, author_scene, read_scene

PRIMS = ("/World/Drone", "/World/Drone/Camera", "/World/Target")


def test_default_scene_parameters(default_scene):
    info = read_scene(default_scene, *PRIMS)
    cam = info.camera
    assert info.thrust_to_weight == pytest.approx(1.9)
    assert (cam.width, cam.height) == (64, 48)
    fx, fy, cx, cy = cam.intrinsics()
    # vertical FOV 60 deg: fy = (H / 2) / tan(30 deg); square pixels
    assert fy == pytest.approx(24.0 / 0.5773503, rel=1e-4)
    assert fx == pytest.approx(fy, rel=1e-4)
    assert (cx, cy) == (32.0, 24.0)
    assert cam.mount_pos_b == pytest.approx((0.06, 0.0, 0.0), abs=1e-6)


def test_newton_imports_drone_and_kinematic_target(default_scene):
    servo = build_servo_model(EnvConfig(num_envs=3))
    assert servo.mass_kg == pytest.approx(0.027, rel=1e-6)
    assert [servo.inertia_kg_m2[i, i] for i in range(3)] == pytest.approx([1.4e-5, 1.4e-5, 2.17e-5], rel=1e-5)
    assert servo.gravity_mps2 == pytest.approx(9.81, rel=1e-6)
    assert servo.target_radius_m == pytest.approx(0.25)
    assert servo.target_color == pytest.approx((1.0, 0.0, 0.0), abs=1e-6)
    assert servo.model.world_count == 3
    assert servo.model.body_count == 3 * servo.bodies_per_world


@pytest.mark.parametrize("prim", PRIMS)
def test_missing_prim_is_named(tmp_path, prim):
    path = tmp_path / "scene.usda"
    author_scene(SceneSpec(), path)
    from pxr import Usd

    stage = Usd.Stage.Open(str(path))
    stage.RemovePrim(prim)
    stage.GetRootLayer().Save()
    with pytest.raises(SceneError, match=prim):
        read_scene(path, *PRIMS)


def test_static_target_is_refused(tmp_path):
    path = tmp_path / "scene.usda"
    author_scene(SceneSpec(), path)
    from pxr import Usd, UsdPhysics

    stage = Usd.Stage.Open(str(path))
    stage.GetPrimAtPath("/World/Target").RemoveAPI(UsdPhysics.RigidBodyAPI)
    stage.GetRootLayer().Save()
    with pytest.raises(SceneError, match="kinematic"):
        read_scene(path, *PRIMS)


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(SceneError, match="not found"):
        read_scene(tmp_path / "nope.usda", *PRIMS)
    bad = tmp_path / "bad.usda"
    bad.write_text("this is not USD")
    with pytest.raises(SceneError, match="cannot read"):
        read_scene(bad, *PRIMS)


def test_achromatic_target_is_refused(tmp_path):
    path = tmp_path / "grey.usda"
    author_scene(SceneSpec(target_color=(0.5, 0.5, 0.5)), path)
    cfg = replace(EnvConfig(num_envs=1), scene=SceneConfig(usd_path=str(path)))
    with pytest.raises(SceneError, match="chromatic"):
        build_servo_model(cfg)


@pytest.mark.parametrize("edit, match", [("offset", "aperture offsets"), ("gravity", "gravity along -z"),
                                         ("y_up", "must be Z-up")])
def test_scenes_the_kernels_cannot_model_are_refused(tmp_path, edit, match):
    """An off-centre principal point or gravity not along -z would be silently wrong in the cue and body-state
    kernels: such a scene is refused by name."""
    path = tmp_path / "scene.usda"
    author_scene(SceneSpec(), path)
    from pxr import Gf, Usd, UsdGeom, UsdPhysics

    stage = Usd.Stage.Open(str(path))
    if edit == "offset":
        UsdGeom.Camera(stage.GetPrimAtPath(PRIMS[1])).CreateHorizontalApertureOffsetAttr(2.0)
    elif edit == "y_up":
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    else:
        scene = next(UsdPhysics.Scene(p) for p in stage.Traverse() if p.IsA(UsdPhysics.Scene))
        scene.GetGravityDirectionAttr().Set(Gf.Vec3f(0.0, -1.0, 0.0))
    stage.GetRootLayer().Save()
    with pytest.raises(SceneError, match=match):
        read_scene(path, *PRIMS)
