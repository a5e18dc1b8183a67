"""Distractors of a scene (issue 27): static coloured shapes, moving ones (kinematic bodies with a motion mode),
and random clutter.

A moving distractor is authored as /World/Distractors/<name> (an Xform with a kinematic RigidBodyAPI and the
`MOTION_ATTRS`) with its shape as the child `Geom`; Newton imports it as a body, so both perception paths draw it
where `newton_servo.kernels.events` moves it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MOTION_ATTRS = {
    "motion": "newton_servo:motion",
    "motion_freq_hz": "newton_servo:motionFreqHz",
    "amplitude_m": "newton_servo:motionAmplitude",
}
"""DistractorSpec field -> its attribute on a moving distractor's prim (a token-like string and two doubles)."""

@dataclass(frozen=True)
class DistractorSpec:
    """A coloured shape (an occluder or a decoy): static, or moving (`motion` set)."""

    name: str
    shape: str = "box"
    """`box` or `sphere`."""
    size_m: float = 0.3
    """Edge length of a box or radius of a sphere [m]."""
    position_m: tuple[float, float, float] = (3.0, 0.6, 1.5)
    color: tuple[float, float, float] = (1.0, 0.0, 0.0)
    motion: str | None = None
    """None: a static shape at `position_m` in every world. A motion mode (`newton_servo.config.MotionMode`): a
    kinematic body that keeps, in each episode, the offset from the target's reset position that `position_m` has
    from the scene's target position, and moves from there as the mode says (`static` holds the offset)."""
    motion_freq_hz: float = 0.25
    """A lateral or helix path's frequency [Hz]."""
    amplitude_m: float = 0.6
    """A lateral path's amplitude [m] (a helix's depth and vertical amplitudes in the default target's proportions)."""


def define_distractor(stage, d: DistractorSpec) -> None:
    """Author distractor `d` under /World/Distractors: a static shape, or a kinematic body with its motion."""
    from pxr import Gf, Sdf, UsdGeom, UsdPhysics  # noqa: PLC0415 (defers pxr)

    from newton_servo.sim.scene import define_shape  # noqa: PLC0415 (scene.py imports this module)

    path = f"/World/Distractors/{d.name}"
    if d.motion is None:
        define_shape(stage, path, d.shape, d.size_m, d.color).AddTranslateOp().Set(Gf.Vec3d(*d.position_m))
        return
    body = UsdGeom.Xform.Define(stage, path)
    body.AddTranslateOp().Set(Gf.Vec3d(*d.position_m))
    UsdPhysics.RigidBodyAPI.Apply(body.GetPrim()).CreateKinematicEnabledAttr(True)
    prim = body.GetPrim()
    prim.CreateAttribute(MOTION_ATTRS["motion"], Sdf.ValueTypeNames.String).Set(str(d.motion))
    prim.CreateAttribute(MOTION_ATTRS["motion_freq_hz"], Sdf.ValueTypeNames.Double).Set(float(d.motion_freq_hz))
    prim.CreateAttribute(MOTION_ATTRS["amplitude_m"], Sdf.ValueTypeNames.Double).Set(float(d.amplitude_m))
    define_shape(stage, f"{path}/Geom", d.shape, d.size_m, d.color)


CLUTTER_REGION_M = ((0.5, 9.0), (-4.5, 4.5), (0.05, 3.2))
"""Where clutter goes (x, y, z bounds) [m]: the drone looks along +x from (0, 0, 1.5)."""
CLUTTER_KEEP_CLEAR_M = ((-0.5, 5.6), (-1.9, 1.9), (0.2, 2.8))
"""...outside the box where the target and the drone start (SPEC 1's reset ranges, with a margin), so clutter
stands behind and beside the target's region and never inside it."""
CLUTTER_MIN_HUE_GAP_DEG = 60.0
"""A clutter colour's hue is at least this far from the target's (it never segments as the target)."""


def make_clutter(count: int, seed: int, target_rgb, prefix: str = "clutter") -> list[DistractorSpec]:
    """`count` random static boxes and spheres (sizes 0.1-0.5 m) of non-target colours, reproducibly from `seed`."""
    from newton_servo.kernels.cues import hue_chroma_np  # noqa: PLC0415 (pure NumPy; defers Warp's import)

    rng = np.random.default_rng([int(seed), 0xC1077E2])
    target_hue = float(hue_chroma_np(np.asarray(target_rgb, dtype=np.float64)[None])[0][0])
    out: list[DistractorSpec] = []
    while len(out) < count:
        pos = np.array([rng.uniform(lo, hi) for lo, hi in CLUTTER_REGION_M])
        size = float(rng.uniform(0.1, 0.5))
        if all(lo - size < x < hi + size for x, (lo, hi) in zip(pos, CLUTTER_KEEP_CLEAR_M, strict=True)):
            continue
        gap = rng.uniform(CLUTTER_MIN_HUE_GAP_DEG, 360.0 - CLUTTER_MIN_HUE_GAP_DEG)
        hue = math.radians((target_hue + gap) % 360.0)
        sat, val = rng.uniform(0.4, 1.0), rng.uniform(0.4, 1.0)
        rgb = _hsv_to_rgb(hue, sat, val)
        out.append(DistractorSpec(name=f"{prefix}_{len(out):03d}", shape=str(rng.choice(["box", "sphere"])),
                                  size_m=round(size, 4), position_m=tuple(round(float(x), 4) for x in pos),
                                  color=tuple(round(c, 4) for c in rgb)))
    return out


def _hsv_to_rgb(h_rad: float, s: float, v: float) -> tuple[float, float, float]:
    h = (math.degrees(h_rad) % 360.0) / 60.0
    c = v * s
    x = c * (1.0 - abs(h % 2.0 - 1.0))
    r, g, b = [(c, x, 0), (x, c, 0), (0, c, x), (0, x, c), (x, 0, c), (c, 0, x)][int(h) % 6]
    m = v - c
    return (r + m, g + m, b + m)


@dataclass(frozen=True)
class MoverInfo:
    """A moving distractor as the environment moves it (`newton_servo.kernels.events.Mover`)."""

    name: str
    body: int
    """Its body index within a world."""
    motion_code: int
    omega_rad_s: float
    amplitudes_m: tuple[float, float, float]
    """(lateral, depth, vertical) amplitudes of a lateral or helix path [m]."""
    offset_m: tuple[float, float, float]
    """Its offset from the target's reset position [m]."""


HELIX_PROPORTIONS = (1.0, 0.45 / 0.6, 0.35 / 0.6)
"""A moving distractor's helix amplitudes over its lateral amplitude (the default target helix's proportions)."""


def distractor_motion(prim) -> dict:
    """A distractor prim's motion, frequency and amplitude (`MOTION_ATTRS`; a missing number: its DistractorSpec
    default); {} for a static shape."""
    attr = prim.GetAttribute(MOTION_ATTRS["motion"])
    if not attr or attr.Get() is None:
        return {}
    out = {"motion": str(attr.Get())}
    for key in ("motion_freq_hz", "amplitude_m"):
        a = prim.GetAttribute(MOTION_ATTRS[key])
        out[key] = float(a.Get()) if a and a.Get() is not None else getattr(DistractorSpec, key)
    return out


def read_movers(stage, bodies: dict, target_prim: str, path) -> list[MoverInfo]:
    """The moving distractors of an open stage (prims with `MOTION_ATTRS` under /World/Distractors), with the body
    index Newton gave each (`bodies`: prim path -> body index)."""
    from pxr import Usd, UsdGeom  # noqa: PLC0415 (defers pxr)

    from newton_servo.kernels.params import MOTION_CODES  # noqa: PLC0415 (pure Python, but Warp's package)
    from newton_servo.sim.scene import SceneError  # noqa: PLC0415 (scene.py imports this module)

    root = stage.GetPrimAtPath("/World/Distractors")
    if not root or not root.IsValid():
        return []
    time = Usd.TimeCode.Default()
    target = UsdGeom.Xformable(stage.GetPrimAtPath(target_prim))
    target_w = target.ComputeLocalToWorldTransform(time).ExtractTranslation()
    out = []
    for prim in root.GetChildren():
        values = distractor_motion(prim)
        if not values:
            continue
        motion, name = values["motion"], str(prim.GetPath())
        if motion not in MOTION_CODES:
            raise SceneError(f"{path}: distractor {name} has motion '{motion}' (use {', '.join(MOTION_CODES)})")
        if name not in bodies:
            raise SceneError(f"{path}: Newton imported no body for the moving distractor {name} (it needs a "
                             "kinematic RigidBodyAPI)")
        at = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time).ExtractTranslation()
        amp = values["amplitude_m"]
        out.append(MoverInfo(name=name, body=int(bodies[name]), motion_code=MOTION_CODES[motion],
                             omega_rad_s=2.0 * math.pi * values["motion_freq_hz"],
                             amplitudes_m=tuple(amp * k for k in HELIX_PROPORTIONS),
                             offset_m=tuple(float(a - b) for a, b in zip(at, target_w, strict=True))))
    return out
