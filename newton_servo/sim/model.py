"""The Newton model of N servo worlds, loaded from the USD scene and replicated.

Each world is a copy of the scene: the drone (a free rigid body), the kinematic target and the static
shapes. Replication keeps the entities of each world contiguous and in the same order, so world w's
body k is `w * bodies_per_world + k`; the tables here describe one world (the prototype).
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass

import newton
import numpy as np
import warp as wp

from newton_servo.config import DEFAULT_SCENE, OCCLUDER_RADIUS_SCALE, EnvConfig, PerceptionConfig, file_sha256
from newton_servo.kernels.cues import color_matches_target
from newton_servo.kernels.rasterize import PRIM_BOX, PRIM_PLANE, PRIM_SPHERE
from newton_servo.sim.distractors import MoverInfo, read_movers
from newton_servo.sim.scene import SceneError, SceneInfo, ensure_default_scene, open_stage, read_scene

_PRIM_OF_GEO = {
    int(newton.GeoType.SPHERE): PRIM_SPHERE,
    int(newton.GeoType.BOX): PRIM_BOX,
    int(newton.GeoType.PLANE): PRIM_PLANE,
}


def pack_rgb(color) -> int:
    """Pack an RGB colour in [0, 1] as 0xAABBGGRR, the layout of SensorCamera's colour image."""
    r, g, b = (int(round(min(max(float(c), 0.0), 1.0) * 255.0)) for c in color)
    return r | (g << 8) | (b << 16) | (255 << 24)


@dataclass
class PrimitiveTable:
    """Coloured primitives of one world for the rasteriser, on the device."""

    kind: wp.array  # (P,) int32: PRIM_SPHERE / PRIM_BOX / PRIM_PLANE
    body: wp.array  # (P,) int32: body index within the world, -1 for static
    xform: wp.array  # (P,) transform: in the body frame, or the world frame if static
    size: wp.array  # (P,) vec3: radius / half extents / plane half extents (0 = infinite) [m]
    color: wp.array  # (P,) uint32 packed RGBA
    candidate: wp.array  # (P,) int32: 1 when its colour passes the target segmentation
    target: wp.array  # (P,) int32: 1 for the target body's own shapes (their size and colour may be randomised)
    count: int


@dataclass
class ServoModel:
    """A finalized Newton model of `num_worlds` servo worlds plus the indices the env needs."""

    model: newton.Model
    scene: SceneInfo
    num_worlds: int
    bodies_per_world: int
    drone_body: int
    """Index of the drone within a world's bodies."""
    target_body: int
    mass_kg: float
    inertia_kg_m2: np.ndarray
    gravity_mps2: float
    target_color: tuple[float, float, float]
    target_radius_m: float
    """Radius of the target's bounding sphere [m] (the sphere radius for a sphere target)."""
    target_is_sphere: bool
    prims: PrimitiveTable
    camera_shape_ids: np.ndarray
    """Per-world shape indices excluded from camera views (the drone's own airframe)."""
    movers: tuple[MoverInfo, ...] = ()
    """The scene's moving distractors (`newton_servo.sim.distractors`)."""
    occluder_body: int = -1
    """The occluder's body index within a world (`ConditionsConfig.occlusion_s`), -1 without one."""


def _body_index(path_body_map: dict, prim_path: str, what: str, scene_path: str) -> int:
    for path, index in path_body_map.items():
        if path == prim_path:
            return int(index)
    raise SceneError(f"{scene_path}: Newton imported no rigid body for the {what} prim {prim_path}")


def build_servo_model(cfg: EnvConfig, num_worlds: int | None = None, requires_grad: bool = False) -> ServoModel:
    """Load the scene of `cfg.scene` into Newton and replicate it into `num_worlds` worlds."""
    scene_cfg = cfg.scene
    usd_path = str(scene_cfg.path)
    if scene_cfg.path == DEFAULT_SCENE:
        ensure_default_scene(usd_path)
    if scene_cfg.sha256 and pathlib.Path(usd_path).is_file() and file_sha256(usd_path) != scene_cfg.sha256:
        raise SceneError(f"{scene_cfg.usd_path} is not the scene the record names (its content hash differs); "
                         f"pass --scene to use this file")
    info = read_scene(usd_path, scene_cfg.drone_prim, scene_cfg.camera_prim, scene_cfg.target_prim)
    num_worlds = cfg.num_envs if num_worlds is None else num_worlds
    proto = newton.ModelBuilder()
    stage = open_stage(usd_path)
    result = proto.add_usd(stage)
    drone, target = _vehicle_and_target(proto, result["path_body_map"], cfg)
    movers = read_movers(stage, result["path_body_map"], scene_cfg.target_prim, scene_cfg.usd_path)
    mass = float(proto.body_mass[drone])
    inertia = np.array(proto.body_inertia[drone], dtype=np.float64).reshape(3, 3)
    if mass <= 0.0 or np.any(np.diag(inertia) <= 0.0):
        raise SceneError(f"{scene_cfg.usd_path}: drone {scene_cfg.drone_prim} needs a positive mass and inertia")
    target_color, target_radius, target_is_sphere = _target_look(proto, target, cfg)
    occluder = _add_occluder(proto, target_radius, cfg) if cfg.conditions.occlusion_s > 0.0 else -1
    prims, own = _primitive_table(proto, drone, target, target_color, cfg)
    builder = newton.ModelBuilder()
    builder.replicate(proto, num_worlds)
    return ServoModel(
        model=builder.finalize(device=cfg.device, requires_grad=requires_grad),
        scene=info,
        num_worlds=num_worlds,
        bodies_per_world=proto.body_count,
        drone_body=drone,
        target_body=target,
        mass_kg=mass,
        inertia_kg_m2=inertia,
        gravity_mps2=float(np.linalg.norm(np.array(proto.gravity, dtype=np.float64))),
        target_color=target_color,
        target_radius_m=target_radius,
        target_is_sphere=target_is_sphere,
        prims=prims,
        camera_shape_ids=np.array(own, dtype=np.int64),
        movers=tuple(movers),
        occluder_body=occluder,
    )


def _add_occluder(proto, target_radius_m: float, cfg: EnvConfig) -> int:
    """A kinematic grey sphere that covers the largest target halfway along the line of sight, parked out of view;
    its body index."""
    largest = target_radius_m * max(1.0, float(cfg.randomization.target_radius_scale[1]))
    body = proto.add_body(xform=wp.transform(wp.vec3(0.0, 0.0, -100.0), wp.quat_identity()), is_kinematic=True,
                          label="occluder")
    proto.add_shape_sphere(body, radius=OCCLUDER_RADIUS_SCALE * largest, color=(0.5, 0.5, 0.5), label="occluder")
    return body


def _vehicle_and_target(proto, bodies: dict, cfg: EnvConfig) -> tuple[int, int]:
    """The drone's and the target's body indices in one world, checked: a free drone and a kinematic target."""
    sc = cfg.scene
    drone = _body_index(bodies, sc.drone_prim, "drone", sc.usd_path)
    target = _body_index(bodies, sc.target_prim, "target", sc.usd_path)
    if not (int(proto.body_flags[target]) & int(newton.BodyFlags.KINEMATIC)):
        raise SceneError(f"{sc.usd_path}: target {sc.target_prim} must be a kinematic body")
    if int(proto.body_flags[drone]) & int(newton.BodyFlags.KINEMATIC):
        raise SceneError(f"{sc.usd_path}: drone {sc.drone_prim} must not be kinematic")
    return drone, target


def _target_look(proto, target: int, cfg: EnvConfig) -> tuple[tuple[float, float, float], float, bool]:
    """The target's colour (chromatic enough to segment), bounding radius [m] and whether it is a sphere."""
    sc, pcfg = cfg.scene, cfg.perception
    target_shapes = [s for s in range(proto.shape_count) if proto.shape_body[s] == target]
    if not target_shapes:
        raise SceneError(f"{sc.usd_path}: target {sc.target_prim} has no shape Newton can load")
    t_shape = target_shapes[0]
    color = tuple(float(c) for c in proto.shape_color[t_shape])
    scale = np.array(proto.shape_scale[t_shape], dtype=np.float64)
    is_sphere = int(proto.shape_type[t_shape]) == int(newton.GeoType.SPHERE)
    if not _matches(np.array(color), color, pcfg):
        raise SceneError(
            f"{sc.usd_path}: target colour {tuple(round(c, 3) for c in color)} is not chromatic "
            f"enough for colour segmentation (chroma below {pcfg.min_chroma})"
        )
    return color, float(scale[0]) if is_sphere else float(np.linalg.norm(scale)), is_sphere


def _matches(rgb, target_color, pcfg: PerceptionConfig) -> bool:
    return bool(color_matches_target(rgb, np.array(target_color), pcfg.hue_tolerance_deg, pcfg.min_chroma))


def _primitive_table(proto, drone: int, target: int, target_color, cfg: EnvConfig) -> tuple[PrimitiveTable, list[int]]:
    """The rasteriser's table of one world's coloured shapes (all but the drone's own, which are returned apart)."""
    sc = cfg.scene
    kinds, prim_body, xforms, sizes, colors, candidates, targets, own = [], [], [], [], [], [], [], []
    for s in range(proto.shape_count):
        body = int(proto.shape_body[s])
        if body == drone:
            own.append(s)
            continue
        geo = int(proto.shape_type[s])
        if geo not in _PRIM_OF_GEO:
            if cfg.perception.mode == "rasterised":
                label = proto.shape_label[s] if s < len(proto.shape_label) else str(s)
                raise SceneError(
                    f"{sc.usd_path}: shape {label} is a {newton.GeoType(geo).name}; the rasteriser draws "
                    "spheres, boxes and planes (use perception mode 'raytraced' for other shapes)"
                )
            continue
        color = np.array(proto.shape_color[s], dtype=np.float64)
        kinds.append(_PRIM_OF_GEO[geo])
        prim_body.append(body)
        xforms.append(proto.shape_transform[s])
        sizes.append(tuple(float(x) for x in proto.shape_scale[s]))
        colors.append(pack_rgb(color))
        candidates.append(1 if _matches(color, target_color, cfg.perception) and geo != int(newton.GeoType.PLANE) else 0)
        targets.append(1 if body == target else 0)
    dev = cfg.device
    table = PrimitiveTable(
        kind=wp.array(np.array(kinds, dtype=np.int32), dtype=wp.int32, device=dev),
        body=wp.array(np.array(prim_body, dtype=np.int32), dtype=wp.int32, device=dev),
        xform=wp.array(xforms, dtype=wp.transform, device=dev),
        size=wp.array(sizes, dtype=wp.vec3, device=dev),
        color=wp.array(np.array(colors, dtype=np.uint32), dtype=wp.uint32, device=dev),
        candidate=wp.array(np.array(candidates, dtype=np.int32), dtype=wp.int32, device=dev),
        target=wp.array(np.array(targets, dtype=np.int32), dtype=wp.int32, device=dev),
        count=len(kinds),
    )
    return table, own
