"""Reading and editing a scene's parameters in place (the USD stays the source of truth).

`scene_parameters(path)` reads what `show` prints; `edit_scene(path, edits, out)` applies edits such as
`target.color=green` to a copy of the stage, checks that the result is still a scene of ours that
Newton's importer loads, and only then writes it (atomically) to `out` (default: `path`). A bad value
leaves every file as it was.
"""

from __future__ import annotations

import math
import pathlib
import tempfile

import numpy as np

from newton_servo.config import MotionMode, PerceptionConfig, choices
from newton_servo.kernels.cues import color_matches_target
from newton_servo.runio import atomic_write_bytes
from newton_servo.sim.distractors import distractor_motion
from newton_servo.sim.scene import (
    RESOLUTION_ATTR,
    ROTOR_ATTRS,
    THRUST_TO_WEIGHT_ATTR,
    DistractorSpec,
    SceneError,
    camera_mount_quat_wxyz,
    define_distractor,
    define_shape,
    open_stage,
    read_rotors,
    read_scene,
)

NAMED_COLORS = {
    "red": (1.0, 0.0, 0.0), "green": (0.0, 1.0, 0.0), "blue": (0.0, 0.0, 1.0), "yellow": (1.0, 1.0, 0.0),
    "cyan": (0.0, 1.0, 1.0), "magenta": (1.0, 0.0, 1.0), "orange": (1.0, 0.5, 0.0), "purple": (0.5, 0.0, 1.0),
    "white": (1.0, 1.0, 1.0), "grey": (0.5, 0.5, 0.5), "gray": (0.5, 0.5, 0.5), "black": (0.0, 0.0, 0.0),
}
MOTION_MODES = choices(MotionMode)
DRONE, CAMERA, TARGET, DISTRACTORS = "/World/Drone", "/World/Drone/Camera", "/World/Target", "/World/Distractors"
ROTOR_KEYS = {
    "vehicle.arm_length": "arm_length_m", "vehicle.torque_to_thrust": "torque_to_thrust_m",
    "vehicle.motor_tau_rise": "tau_rise_s", "vehicle.motor_tau_fall": "tau_fall_s",
}
"""Edit key -> RotorInfo field (its attribute: `ROTOR_ATTRS`)."""
EDITABLE = (
    "target.color", "target.size", "target.shape", "target.position", "camera.focal_length", "camera.resolution",
    "camera.pitch", "vehicle.mass", "vehicle.thrust_to_weight", "vehicle.inertia", *ROTOR_KEYS,
)


def parse_color(text: str) -> tuple[float, float, float]:
    """A colour name, `#rrggbb`, or `r,g,b` in [0, 1]."""
    t = str(text).strip().lower()
    if t in NAMED_COLORS:
        return NAMED_COLORS[t]
    if t.startswith("#") and len(t) == 7:
        try:
            return tuple(int(t[i : i + 2], 16) / 255.0 for i in (1, 3, 5))
        except ValueError:
            pass
    parts = t.split(",")
    if len(parts) == 3:
        try:
            rgb = tuple(float(p) for p in parts)
        except ValueError:
            rgb = None
        if rgb is not None and all(0.0 <= c <= 1.0 for c in rgb):
            return rgb
    raise SceneError(f"unknown colour '{text}' (use a name: {', '.join(sorted(set(NAMED_COLORS)))}; #rrggbb; or r,g,b in [0, 1])")


def parse_vector(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(p) for p in str(text).replace("x", ",").split(","))
    except ValueError:
        vals = ()
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise SceneError(f"{what} needs {n} comma-separated numbers, got '{text}'")
    return vals


def parse_positive(text: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise SceneError(f"{what} must be a number, got '{text}'") from None
    if not (v > 0.0 and math.isfinite(v)):
        raise SceneError(f"{what} must be positive, got {text}")
    return v


def _target_geom(stage):
    from pxr import Usd, UsdGeom  # noqa: PLC0415 (defers pxr)

    for prim in Usd.PrimRange(stage.GetPrimAtPath(TARGET)):
        if prim.IsA(UsdGeom.Sphere) or prim.IsA(UsdGeom.Cube):
            return prim
    raise SceneError(f"the target {TARGET} has no sphere or cube geometry to edit")


def _shape_info(prim) -> tuple[str, float, tuple[float, float, float]]:
    from pxr import UsdGeom  # noqa: PLC0415 (defers pxr)

    color = tuple(float(c) for c in (UsdGeom.Gprim(prim).GetDisplayColorAttr().Get() or [(1, 1, 1)])[0])
    if prim.IsA(UsdGeom.Sphere):
        return "sphere", float(UsdGeom.Sphere(prim).GetRadiusAttr().Get()), color
    return "box", float(UsdGeom.Cube(prim).GetSizeAttr().Get()), color


def _translate_op(prim):
    from pxr import UsdGeom  # noqa: PLC0415 (defers pxr)

    xf = UsdGeom.Xformable(prim)
    for op in xf.GetOrderedXformOps():
        if op.GetOpType() == UsdGeom.XformOp.TypeTranslate:
            return op
    return xf.AddTranslateOp()


def scene_parameters(path) -> dict:
    """The editable parameters of a scene, as `show` prints them."""
    from pxr import UsdGeom, UsdPhysics  # noqa: PLC0415 (defers pxr)

    info = read_scene(path, DRONE, CAMERA, TARGET)
    stage = open_stage(path)
    drone = stage.GetPrimAtPath(DRONE)
    mass = UsdPhysics.MassAPI(drone)
    shape, size, color = _shape_info(_target_geom(stage))
    pos = _translate_op(stage.GetPrimAtPath(TARGET)).Get()
    cam = info.camera
    q = cam.mount_quat_b  # xyzw; pitch about body y recovered from the forward axis
    fwd = _rotate((q[3], q[0], q[1], q[2]), (0.0, 0.0, -1.0))
    distractors = []
    root = stage.GetPrimAtPath(DISTRACTORS)
    if root and root.IsValid():
        for child in root.GetChildren():
            geoms = [child] if child.IsA(UsdGeom.Sphere) or child.IsA(UsdGeom.Cube) else [
                g for g in child.GetChildren() if g.IsA(UsdGeom.Sphere) or g.IsA(UsdGeom.Cube)]
            if geoms:
                dshape, dsize, dcolor = _shape_info(geoms[0])
                dpos = _translate_op(child).Get()
                distractors.append({"name": child.GetName(), "shape": dshape, "size_m": dsize, "color": list(dcolor),
                                    "position_m": [float(x) for x in (dpos or (0, 0, 0))], **distractor_motion(child)})
    return {
        "file": str(path),
        "vehicle": {"mass_kg": float(mass.GetMassAttr().Get()),
                    "inertia_kg_m2": [float(x) for x in mass.GetDiagonalInertiaAttr().Get()],
                    "thrust_to_weight": info.thrust_to_weight, **vars(info.rotors),
                    "rotor_defaults": list(read_rotors(drone, path)[1])},
        "camera": {"focal_length_mm": cam.focal_length_mm, "horizontal_aperture_mm": cam.horizontal_aperture_mm,
                   "vertical_aperture_mm": cam.vertical_aperture_mm, "resolution_px": [cam.width, cam.height],
                   "pitch_deg": round(math.degrees(math.atan2(fwd[2], math.hypot(fwd[0], fwd[1]))), 6),
                   "mount_m": list(cam.mount_pos_b)},
        "target": {"shape": shape, "size_m": size if shape == "sphere" else size / 2.0, "color": list(color),
                   "position_m": [float(x) for x in (pos or (0, 0, 0))]},
        "distractors": distractors,
    }


def _rotate(q_wxyz, v):
    w, x, y, z = q_wxyz
    vx, vy, vz = v
    # v' = q v q*, expanded
    tx, ty, tz = 2 * (y * vz - z * vy), 2 * (z * vx - x * vz), 2 * (x * vy - y * vx)
    return (vx + w * tx + y * tz - z * ty, vy + w * ty + z * tx - x * tz, vz + w * tz + x * ty - y * tx)


def _set_target_shape(stage, shape: str) -> None:
    geom = _target_geom(stage)
    old_shape, size, color = _shape_info(geom)
    if shape == old_shape:
        return
    if shape not in ("sphere", "box"):
        raise SceneError(f"target.shape must be sphere or box, got '{shape}'")
    half = size if old_shape == "sphere" else size / 2.0
    path = str(geom.GetPath())
    stage.RemovePrim(path)
    define_shape(stage, path, shape, half if shape == "sphere" else 2.0 * half, color)


def apply_edit(stage, key: str, value: str) -> None:
    """Apply one `key=value` edit to an open stage (see EDITABLE)."""
    from pxr import Gf, Sdf, UsdGeom, UsdPhysics  # noqa: PLC0415 (defers pxr)

    if key == "target.color":
        UsdGeom.Gprim(_target_geom(stage)).GetDisplayColorAttr().Set([Gf.Vec3f(*parse_color(value))])
    elif key == "target.size":
        size = parse_positive(value, "target.size")
        geom = _target_geom(stage)
        if geom.IsA(UsdGeom.Sphere):
            UsdGeom.Sphere(geom).GetRadiusAttr().Set(size)
        else:
            UsdGeom.Cube(geom).GetSizeAttr().Set(2.0 * size)
    elif key == "target.shape":
        _set_target_shape(stage, str(value).strip().lower())
    elif key == "target.position":
        _translate_op(stage.GetPrimAtPath(TARGET)).Set(Gf.Vec3d(*parse_vector(value, 3, "target.position")))
    elif key == "camera.focal_length":
        UsdGeom.Camera(stage.GetPrimAtPath(CAMERA)).GetFocalLengthAttr().Set(parse_positive(value, key))
    elif key == "camera.resolution":
        w, h = parse_vector(value, 2, "camera.resolution (WxH)")
        if w != int(w) or h != int(h) or w < 1 or h < 1:
            raise SceneError(f"camera.resolution must be two positive integers, got '{value}'")
        cam = UsdGeom.Camera(stage.GetPrimAtPath(CAMERA))
        cam.GetPrim().CreateAttribute(RESOLUTION_ATTR, Sdf.ValueTypeNames.Int2).Set(Gf.Vec2i(int(w), int(h)))
        # square pixels: keep the vertical aperture (vertical FOV), match the horizontal one to W / H
        cam.GetHorizontalApertureAttr().Set(float(cam.GetVerticalApertureAttr().Get()) * w / h)
    elif key == "camera.pitch":
        try:
            pitch = float(value)
        except ValueError:
            raise SceneError(f"camera.pitch must be a number of degrees, got '{value}'") from None
        if not -90.0 < pitch < 90.0:
            raise SceneError(f"camera.pitch must lie in (-90, 90) degrees, got {pitch}")
        xf = UsdGeom.Xformable(stage.GetPrimAtPath(CAMERA))
        orient = [op for op in xf.GetOrderedXformOps() if op.GetOpType() == UsdGeom.XformOp.TypeOrient]
        op = orient[0] if orient else xf.AddOrientOp()
        op.Set(Gf.Quatf(*camera_mount_quat_wxyz(pitch)))
    elif key == "vehicle.mass":
        UsdPhysics.MassAPI(stage.GetPrimAtPath(DRONE)).GetMassAttr().Set(parse_positive(value, key))
    elif key == "vehicle.thrust_to_weight":
        ttw = parse_positive(value, key)
        if ttw <= 1.0:
            raise SceneError(f"vehicle.thrust_to_weight must exceed 1 to hover, got {ttw}")
        stage.GetPrimAtPath(DRONE).CreateAttribute(THRUST_TO_WEIGHT_ATTR, Sdf.ValueTypeNames.Float).Set(ttw)
    elif key == "vehicle.inertia":
        inertia = parse_vector(value, 3, "vehicle.inertia")
        if min(inertia) <= 0.0:
            raise SceneError(f"vehicle.inertia must be positive, got '{value}'")
        UsdPhysics.MassAPI(stage.GetPrimAtPath(DRONE)).GetDiagonalInertiaAttr().Set(Gf.Vec3f(*inertia))
    elif key in ROTOR_KEYS:
        attr = ROTOR_ATTRS[ROTOR_KEYS[key]]
        stage.GetPrimAtPath(DRONE).CreateAttribute(attr, Sdf.ValueTypeNames.Double).Set(parse_positive(value, key))
    else:
        raise SceneError(f"cannot edit '{key}' (editable: {', '.join(EDITABLE)})")


def add_distractor(stage, d: DistractorSpec) -> None:
    if not d.name.isidentifier():
        raise SceneError(f"distractor name '{d.name}' must be a plain identifier (letters, digits, _)")
    path = f"{DISTRACTORS}/{d.name}"
    if stage.GetPrimAtPath(path):
        raise SceneError(f"the scene already has a distractor {path}")
    if not d.size_m > 0.0:
        raise SceneError(f"distractor size must be positive, got {d.size_m}")
    if d.motion is not None and d.motion not in MOTION_MODES:
        raise SceneError(f"distractor motion must be one of {', '.join(MOTION_MODES)}, got '{d.motion}'")
    if not (d.motion_freq_hz >= 0.0 and d.amplitude_m >= 0.0):
        raise SceneError("a distractor's motion frequency and amplitude must be >= 0")
    define_distractor(stage, d)


def remove_distractor(stage, name: str) -> None:
    path = f"{DISTRACTORS}/{name}"
    if not stage.GetPrimAtPath(path):
        raise SceneError(f"the scene has no distractor {path}")
    stage.RemovePrim(path)


def check_newton_loads(path) -> None:
    """Import the scene with Newton's USD importer, as the environment will."""
    import newton  # noqa: PLC0415 (defers newton, seconds to import: a bad edit is refused before it)

    try:
        newton.ModelBuilder().add_usd(open_stage(path))
    except Exception as exc:
        raise SceneError(f"Newton's importer refused the edited scene: {exc}") from None


def check_target_chromatic(path) -> None:
    """The environment segments the target by hue: refuse a grey, white or black one (as ServoEnv would)."""
    color = np.array(scene_parameters(path)["target"]["color"], dtype=np.float64)
    pcfg = PerceptionConfig()
    if not color_matches_target(color, color, pcfg.hue_tolerance_deg, pcfg.min_chroma):
        raise SceneError(f"target colour {tuple(round(float(c), 3) for c in color)} is not chromatic enough for "
                         f"colour segmentation (chroma below {pcfg.min_chroma}); choose a hue such as red or green")


def edit_scene(path, apply, out=None) -> pathlib.Path:
    """Open `path`, run `apply(stage)`, validate, and write to `out` (default `path`), atomically."""
    path = pathlib.Path(path)
    out = pathlib.Path(out) if out is not None else path
    read_scene(path, DRONE, CAMERA, TARGET)  # refuse a file that is not a scene of ours
    stage = open_stage(path)
    apply(stage)
    with tempfile.TemporaryDirectory() as tmp:
        staged = pathlib.Path(tmp) / out.name
        stage.GetRootLayer().Export(str(staged))
        read_scene(staged, DRONE, CAMERA, TARGET)
        check_target_chromatic(staged)
        check_newton_loads(staged)
        data = staged.read_bytes()
    atomic_write_bytes(out, data)
    return out
