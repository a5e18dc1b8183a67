"""The USD scene: authoring the default scene with `pxr`, and reading a scene back with validation.

Layout of a newton-servo scene (Z-up, metres):

    /World                      Xform, default prim
    /World/PhysicsScene         UsdPhysics.Scene (gravity)
    /World/Ground               UsdGeom.Plane with CollisionAPI
    /World/Drone                rigid body (RigidBodyAPI, MassAPI), `newton_servo:thrustToWeight`, rotor
                                attributes (`ROTOR_ATTRS`: arm length, torque-to-thrust ratio, motor time constants)
    /World/Drone/Frame          visual box of the airframe
    /World/Drone/Camera         UsdGeom.Camera looking along body +x, `newton_servo:resolution`
    /World/Target               kinematic rigid body (a static shape could not move)
    /World/Target/Geom          Sphere or Cube with displayColor
    /World/Distractors/<name>   optional coloured Sphere or Cube: static; or a kinematic body (Xform with
                                RigidBodyAPI, its Geom child) with `MOTION_ATTRS`, a moving distractor

The USD camera looks along its local -Z with +Y up; the mount rotates that onto the body's +x
(forward) with +Y on body +z (up), then pitches it by the mount pitch (positive looks up).
"""

from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass, field

import numpy as np

from newton_servo.runio import atomic_write_bytes
from newton_servo.sim.distractors import DistractorSpec, define_distractor  # noqa: F401 (re-exported)

RESOLUTION_ATTR = "newton_servo:resolution"
THRUST_TO_WEIGHT_ATTR = "newton_servo:thrustToWeight"
ROTOR_ATTRS = {
    "arm_length_m": "newton_servo:armLength",
    "torque_to_thrust_m": "newton_servo:torqueToThrust",
    "tau_rise_s": "newton_servo:motorTauRise",
    "tau_fall_s": "newton_servo:motorTauFall",
}
"""RotorInfo field -> its attribute on the drone prim (doubles, so an authored value reads back exactly)."""
CAMERA_BASE_QUAT_WXYZ = (0.5, 0.5, -0.5, -0.5)
"""Rotates the USD camera frame (-Z forward, +Y up) onto the body frame (+x forward, +z up)."""


class SceneError(ValueError):
    """A scene file that is not a usable newton-servo scene; the message names the problem."""


@dataclass(frozen=True)
class RotorInfo:
    """The X-quadrotor behind the wrench (`newton_servo.kernels.actuators`), by default a Crazyflie 2.x's.

    A scene without these attributes (every scene authored before issue 26, the committed scenes/servo.usda among
    them) reads these defaults. The scene's mass and inertia (0.027 kg; 1.4e-5, 2.17e-5 kg m^2) are those of
    gym-pybullet-drones' cf2x.urdf; each source below was chosen to fit that vehicle.
    """

    arm_length_m: float = 0.0397
    """Centre to rotor axis [m]: cf2x.urdf `arm="0.0397"`; L2F's crazyflie rotors at (+-0.028, +-0.028) m agree
    (0.0396). The firmware's ARM_LENGTH 0.046 m is half the 92 mm size Bitcraze quotes with the motor mounts."""
    torque_to_thrust_m: float = 0.005964552
    """Yaw moment per newton of rotor thrust [m]: Förster, "System Identification of the Crazyflie 2.0 Nano
    Quadrocopter" (ETH Zurich BSc thesis, 2015), crazyflie-firmware's THRUST2TORQUE. (cf2x.urdf's km / kf =
    0.0251 m is four times larger; L2F uses 4.665e-3 m.)"""
    tau_rise_s: float = 0.072
    """Motor time constant while the command is above the thrust [s]: L2F's crazyflie rotor_time_constants_rising
    (RLtools; Eschmann et al., "Learning to Fly in Seconds", RA-L 2024). L2F lags the rotor speed; the thrust
    (~ speed^2) has the same small-signal time constant."""
    tau_fall_s: float = 0.072
    """Motor time constant while the command is below the thrust [s]: L2F's rotor_time_constants_falling."""


@dataclass(frozen=True)
class SceneSpec:
    """Parameters of an authored scene (SPEC 1 defaults: Crazyflie scale, 64x48 px, 60 deg vertical FOV)."""

    mass_kg: float = 0.027
    inertia_kg_m2: tuple[float, float, float] = (1.4e-5, 1.4e-5, 2.17e-5)
    thrust_to_weight: float = 1.9
    rotors: RotorInfo = RotorInfo()
    """Rotor geometry and motor time constants, authored as the drone's `ROTOR_ATTRS`."""
    frame_size_m: tuple[float, float, float] = (0.09, 0.09, 0.03)
    spawn_position_m: tuple[float, float, float] = (0.0, 0.0, 1.5)
    camera_offset_m: tuple[float, float, float] = (0.06, 0.0, 0.0)
    """Camera position in the body frame; ahead of the frame box so rays start outside it."""
    camera_pitch_deg: float = 0.0
    focal_length_mm: float = 50.0
    horizontal_aperture_mm: float = 76.98
    vertical_aperture_mm: float = 57.735
    resolution_px: tuple[int, int] = (64, 48)
    """(width, height)."""
    target_shape: str = "sphere"
    target_size_m: float = 0.25
    """Radius of a sphere target or half the edge of a box target [m]."""
    target_position_m: tuple[float, float, float] = (3.0, 0.0, 1.5)
    target_color: tuple[float, float, float] = (1.0, 0.0, 0.0)
    ground_color: tuple[float, float, float] = (0.2, 0.2, 0.2)
    distractors: tuple[DistractorSpec, ...] = field(default_factory=tuple)


@dataclass(frozen=True)
class CameraInfo:
    """Pinhole intrinsics [px] and mount of the drone camera, as read from USD."""

    width: int
    height: int
    focal_length_mm: float
    horizontal_aperture_mm: float
    vertical_aperture_mm: float
    mount_pos_b: tuple[float, float, float]
    """Camera origin in the drone body frame [m]."""
    mount_quat_b: tuple[float, float, float, float]
    """Camera orientation in the drone body frame, xyzw (Warp's order)."""

    def intrinsics(self, focal_scale: float = 1.0) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) [px], principal point at the image centre."""
        f = self.focal_length_mm * focal_scale
        return (
            f / self.horizontal_aperture_mm * self.width,
            f / self.vertical_aperture_mm * self.height,
            0.5 * self.width,
            0.5 * self.height,
        )


@dataclass(frozen=True)
class SceneInfo:
    """What the environment takes from a scene file."""

    path: str
    thrust_to_weight: float
    camera: CameraInfo
    rotors: RotorInfo = RotorInfo()
    """From the drone prim's `ROTOR_ATTRS`; an attribute the file lacks has its Crazyflie default."""


def _stage_modules():
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics  # noqa: PLC0415 (defers pxr: argument errors come first)

    return Gf, Sdf, Usd, UsdGeom, UsdPhysics


def define_shape(stage, path: str, shape: str, size_m: float, color):
    """A sphere (radius `size_m`) or box (edge `size_m`) prim at `path` with a display colour."""
    Gf, _, _, UsdGeom, _ = _stage_modules()
    if shape == "sphere":
        geom = UsdGeom.Sphere.Define(stage, path)
        geom.CreateRadiusAttr(float(size_m))
    elif shape == "box":
        geom = UsdGeom.Cube.Define(stage, path)
        geom.CreateSizeAttr(float(size_m))
    else:
        raise SceneError(f"unknown shape '{shape}' (use 'sphere' or 'box')")
    geom.CreateDisplayColorAttr([Gf.Vec3f(*map(float, color))])
    return geom


def camera_mount_quat_wxyz(pitch_deg: float) -> tuple[float, float, float, float]:
    """Mount orientation in the body frame: the base rotation, then a pitch about body y (up positive)."""
    half = -0.5 * math.radians(pitch_deg)  # rotating about +y by a positive angle looks down
    qp = np.array([math.cos(half), 0.0, math.sin(half), 0.0])
    qb = np.array(CAMERA_BASE_QUAT_WXYZ)
    w1, x1, y1, z1 = qp
    w2, x2, y2, z2 = qb
    return (
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    )


def author_scene(spec: SceneSpec, path: str | pathlib.Path) -> pathlib.Path:
    """Write a scene from `spec` to `path` (USDA), replacing any file there."""
    Gf, Sdf, Usd, UsdGeom, UsdPhysics = _stage_modules()
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())

    scene = UsdPhysics.Scene.Define(stage, "/World/PhysicsScene")
    scene.CreateGravityDirectionAttr(Gf.Vec3f(0.0, 0.0, -1.0))
    scene.CreateGravityMagnitudeAttr(9.81)

    ground = UsdGeom.Plane.Define(stage, "/World/Ground")
    ground.CreateAxisAttr(UsdGeom.Tokens.z)
    ground.CreateWidthAttr(200.0)
    ground.CreateLengthAttr(200.0)
    ground.CreateDisplayColorAttr([Gf.Vec3f(*spec.ground_color)])
    UsdPhysics.CollisionAPI.Apply(ground.GetPrim())

    drone = UsdGeom.Xform.Define(stage, "/World/Drone")
    drone.AddTranslateOp().Set(Gf.Vec3d(*spec.spawn_position_m))
    UsdPhysics.RigidBodyAPI.Apply(drone.GetPrim())
    mass = UsdPhysics.MassAPI.Apply(drone.GetPrim())
    mass.CreateMassAttr(float(spec.mass_kg))
    mass.CreateDiagonalInertiaAttr(Gf.Vec3f(*spec.inertia_kg_m2))
    mass.CreateCenterOfMassAttr(Gf.Vec3f(0.0, 0.0, 0.0))
    attr = drone.GetPrim().CreateAttribute(THRUST_TO_WEIGHT_ATTR, Sdf.ValueTypeNames.Float)
    attr.Set(float(spec.thrust_to_weight))
    for name, attr_name in ROTOR_ATTRS.items():
        drone.GetPrim().CreateAttribute(attr_name, Sdf.ValueTypeNames.Double).Set(float(getattr(spec.rotors, name)))
    frame = UsdGeom.Cube.Define(stage, "/World/Drone/Frame")
    frame.CreateSizeAttr(1.0)
    frame.AddScaleOp().Set(Gf.Vec3f(*spec.frame_size_m))
    frame.CreateDisplayColorAttr([Gf.Vec3f(0.1, 0.1, 0.1)])

    camera = UsdGeom.Camera.Define(stage, "/World/Drone/Camera")
    camera.AddTranslateOp().Set(Gf.Vec3d(*spec.camera_offset_m))
    camera.AddOrientOp().Set(Gf.Quatf(*camera_mount_quat_wxyz(spec.camera_pitch_deg)))
    camera.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    camera.CreateFocalLengthAttr(float(spec.focal_length_mm))
    camera.CreateHorizontalApertureAttr(float(spec.horizontal_aperture_mm))
    camera.CreateVerticalApertureAttr(float(spec.vertical_aperture_mm))
    camera.CreateClippingRangeAttr(Gf.Vec2f(0.01, 100.0))
    res = camera.GetPrim().CreateAttribute(RESOLUTION_ATTR, Sdf.ValueTypeNames.Int2)
    res.Set(Gf.Vec2i(*map(int, spec.resolution_px)))

    target = UsdGeom.Xform.Define(stage, "/World/Target")
    target.AddTranslateOp().Set(Gf.Vec3d(*spec.target_position_m))
    body = UsdPhysics.RigidBodyAPI.Apply(target.GetPrim())
    body.CreateKinematicEnabledAttr(True)
    size = spec.target_size_m if spec.target_shape == "sphere" else 2.0 * spec.target_size_m
    define_shape(stage, "/World/Target/Geom", spec.target_shape, size, spec.target_color)

    for d in spec.distractors:
        define_distractor(stage, d)
    stage.GetRootLayer().Export(str(path))
    return path


def open_stage(path: str | pathlib.Path):
    """Open a USD file, with a clear error for a missing or unreadable one."""
    _, Sdf, Usd, _, _ = _stage_modules()
    path = pathlib.Path(path)
    if not path.is_file():
        raise SceneError(f"scene file not found: {path}")
    try:
        # an anonymous copy of the file: never a layer cached (and maybe edited) earlier in this process
        layer = Sdf.Layer.OpenAsAnonymous(str(path))
        stage = Usd.Stage.Open(layer) if layer is not None else None
    except Exception as exc:  # pxr raises Tf.ErrorException with a long trace
        raise SceneError(f"cannot read {path} as USD: {str(exc).strip().splitlines()[-1]}") from None
    if stage is None:
        raise SceneError(f"cannot read {path} as USD")
    return stage


def _require(stage, prim_path: str, what: str, path):
    prim = stage.GetPrimAtPath(prim_path)
    if not prim or not prim.IsValid():
        raise SceneError(f"{path}: the scene has no {what} prim at {prim_path}")
    return prim


def read_scene(path: str | pathlib.Path, drone_prim: str, camera_prim: str, target_prim: str) -> SceneInfo:
    """Read and validate the parameters the environment takes from a scene file."""
    Gf, _, Usd, UsdGeom, UsdPhysics = _stage_modules()
    stage = open_stage(path)
    drone = _require(stage, drone_prim, "drone", path)
    cam_prim = _require(stage, camera_prim, "camera", path)
    target = _require(stage, target_prim, "target", path)
    if not drone.HasAPI(UsdPhysics.RigidBodyAPI):
        raise SceneError(f"{path}: drone prim {drone_prim} is not a rigid body (no RigidBodyAPI)")
    if not drone.HasAPI(UsdPhysics.MassAPI):
        raise SceneError(f"{path}: drone prim {drone_prim} has no MassAPI (mass and inertia)")
    if not target.HasAPI(UsdPhysics.RigidBodyAPI):
        raise SceneError(
            f"{path}: target prim {target_prim} is not a rigid body; make it a kinematic body so it can move"
        )
    if not cam_prim.IsA(UsdGeom.Camera):
        raise SceneError(f"{path}: camera prim {camera_prim} is not a UsdGeom.Camera")
    if not any(child.IsA(UsdGeom.Gprim) for child in Usd.PrimRange(target)):
        raise SceneError(f"{path}: target prim {target_prim} has no geometry")
    ttw_attr = drone.GetAttribute(THRUST_TO_WEIGHT_ATTR)
    if not ttw_attr or ttw_attr.Get() is None:
        raise SceneError(f"{path}: drone prim {drone_prim} has no {THRUST_TO_WEIGHT_ATTR} attribute")
    ttw = float(ttw_attr.Get())
    res_attr = cam_prim.GetAttribute(RESOLUTION_ATTR)
    if not res_attr or res_attr.Get() is None:
        raise SceneError(f"{path}: camera prim {camera_prim} has no {RESOLUTION_ATTR} attribute")
    width, height = (int(x) for x in res_attr.Get())
    cam = UsdGeom.Camera(cam_prim)
    focal = float(cam.GetFocalLengthAttr().Get())
    h_ap = float(cam.GetHorizontalApertureAttr().Get())
    v_ap = float(cam.GetVerticalApertureAttr().Get())
    if ttw <= 1.0:
        raise SceneError(f"{path}: thrust-to-weight ratio {ttw} must exceed 1 to hover")
    if min(width, height) <= 0 or min(focal, h_ap, v_ap) <= 0.0:
        raise SceneError(f"{path}: camera {camera_prim} needs a positive resolution, focal length and apertures")
    offsets = (cam.GetHorizontalApertureOffsetAttr().Get() or 0.0, cam.GetVerticalApertureOffsetAttr().Get() or 0.0)
    if any(abs(float(o)) > 1e-9 for o in offsets):  # the cue kernels put the principal point at the image centre
        raise SceneError(f"{path}: camera {camera_prim} has aperture offsets {offsets}; the principal point must be "
                         "at the image centre (offsets 0)")
    _require_z_up_gravity(stage, path, UsdGeom, UsdPhysics)

    time = Usd.TimeCode.Default()
    cam_w = UsdGeom.Xformable(cam_prim).ComputeLocalToWorldTransform(time)
    drone_w = UsdGeom.Xformable(drone).ComputeLocalToWorldTransform(time)
    rel = cam_w * drone_w.GetInverse()  # row-vector convention: p_w = p_c * cam_w
    pos = rel.ExtractTranslation()
    rot = rel.ExtractRotationQuat()
    imag = rot.GetImaginary()
    mount = CameraInfo(
        width=width,
        height=height,
        focal_length_mm=focal,
        horizontal_aperture_mm=h_ap,
        vertical_aperture_mm=v_ap,
        mount_pos_b=(float(pos[0]), float(pos[1]), float(pos[2])),
        mount_quat_b=(float(imag[0]), float(imag[1]), float(imag[2]), float(rot.GetReal())),
    )
    return SceneInfo(path=str(path), thrust_to_weight=ttw, camera=mount, rotors=read_rotors(drone, path)[0])


def read_rotors(drone, path) -> tuple[RotorInfo, tuple[str, ...]]:
    """The drone prim's rotor attributes (a missing one: its Crazyflie default) and the fields that defaulted."""
    values, defaulted = {}, []
    for name, attr_name in ROTOR_ATTRS.items():
        attr = drone.GetAttribute(attr_name)
        if not attr or attr.Get() is None:
            defaulted.append(name)
            continue
        v = attr.Get()
        v = float(v) if isinstance(v, (int, float)) else math.nan
        if not (math.isfinite(v) and v > 0.0):
            raise SceneError(f"{path}: drone prim {drone.GetPath()} has {attr_name} = {attr.Get()}; it must be a "
                             "positive number")
        values[name] = v
    return RotorInfo(**values), tuple(defaulted)


def _require_z_up_gravity(stage, path, UsdGeom, UsdPhysics) -> None:
    """The body-state and termination kernels take gravity along world -z: refuse a stage that is not Z-up or
    whose physics scene points gravity elsewhere."""
    if UsdGeom.GetStageUpAxis(stage) != UsdGeom.Tokens.z:
        raise SceneError(f"{path}: the stage's up axis is {UsdGeom.GetStageUpAxis(stage)}; scenes must be Z-up")
    for prim in stage.Traverse():
        if not prim.IsA(UsdPhysics.Scene):
            continue
        d = UsdPhysics.Scene(prim).GetGravityDirectionAttr().Get()
        d = (0.0, 0.0, 0.0) if d is None else tuple(float(x) for x in d)
        if d == (0.0, 0.0, 0.0):  # 'down the up axis', which is Z
            continue
        n = sum(x * x for x in d) ** 0.5
        if abs(d[0]) / n > 1e-6 or abs(d[1]) / n > 1e-6 or d[2] >= 0:
            raise SceneError(f"{path}: {prim.GetPath()} points gravity along {d}; scenes must have gravity along -z")


def ensure_default_scene(path: str | pathlib.Path) -> None:
    """Author the default scene at `path` if the file is missing (the repository ships it)."""
    if not pathlib.Path(path).exists():
        author_scene(SceneSpec(), path)


def copy_scene(path: str | pathlib.Path, folder: str | pathlib.Path) -> pathlib.Path:
    """Copy the scene at `path` into `folder` as `scene.<ext>` (written atomically) and return the copy's path.

    A file that composes others (sublayers, references, payloads) is flattened into one `scene.usda`, so the copy
    stands alone; a self-contained file is copied byte for byte."""
    from pxr import Sdf, Usd  # noqa: PLC0415 (defers pxr)

    src = pathlib.Path(path)
    layer = Sdf.Layer.FindOrOpen(str(src))
    if layer is None:
        raise SceneError(f"{src}: not a USD file")
    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if layer.GetCompositionAssetDependencies():
        out = folder / "scene.usda"
        atomic_write_bytes(out, Usd.Stage.Open(str(src)).Flatten().ExportToString().encode())
    else:
        out = folder / f"scene{src.suffix if src.suffix in ('.usd', '.usda', '.usdc') else '.usda'}"
        atomic_write_bytes(out, src.read_bytes())
    return out
