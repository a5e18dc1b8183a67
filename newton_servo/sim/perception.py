"""The cue pipeline, one pluggable stage: state in, cue out (SPEC 2).

`Perception.compute` fills `cue` (num_envs,) vec4 = (u, v, d, visible) and `pixel_count` from the
current state. Two implementations share the segmentation-and-moments kernel:

- `RasterPerception`: a Warp kernel rasterises the scene's coloured primitives into each
  environment's colour and depth buffers (training default, CPU and GPU);
- `RaytracePerception`: Newton's `SensorCamera` ray-traces the lit, shaded RGB and forward depth.

A third (a learned detector, say) subclasses `Perception` and implements `render`, writing
`color`, `depth` and `roi`; or overrides `compute` altogether and writes `cue` itself.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
import warp as wp
from newton.sensors import SensorCamera

from newton_servo.config import PerceptionConfig
from newton_servo.kernels.cues import launch_segment_target_cues, target_hue_deg
from newton_servo.kernels.rasterize import CamPrim, launch_rasterize_primitives
from newton_servo.kernels.views import launch_fill_full_roi, launch_select_views
from newton_servo.sim.model import ServoModel


class Perception(ABC):
    """Base class: owns the image buffers and runs the shared segmentation on them."""

    def __init__(self, servo: ServoModel, cfg: PerceptionConfig, num_envs: int, device: str):
        self.servo = servo
        self.cfg = cfg
        self.num_envs = num_envs
        self.device = device
        cam = servo.scene.camera
        self.width = cam.width
        self.height = cam.height
        self.focal_scale = 1.0
        self.intrinsics = wp.array([wp.vec4(*cam.intrinsics())], dtype=wp.vec4, device=device)
        self.target_hue_deg = target_hue_deg(servo.target_color)
        shape = (num_envs, self.height, self.width)
        self.color = wp.zeros(shape, dtype=wp.uint32, device=device)  # (N, H, W) packed RGBA
        self.depth = wp.zeros(shape, dtype=wp.float32, device=device)  # (N, H, W) forward depth [m]
        self.roi = wp.zeros(num_envs, dtype=wp.vec4i, device=device)  # (N,) x0, y0, x1, y1 inclusive
        self.moments = wp.zeros(num_envs, dtype=wp.vec4, device=device)  # (N,) mask count, sum x, sum y, sum depth
        self.cue = wp.zeros(num_envs, dtype=wp.vec4, device=device)  # (N,) u, v, d, visible
        self.pixel_count = wp.zeros(num_envs, dtype=wp.int32, device=device)  # (N,)
        self.no_mask = wp.empty(0, dtype=wp.int32, device=device)

    def set_focal_scale(self, scale: float) -> None:
        """Scale the focal length (SPEC 7.5); call between steps, not inside one."""
        if not scale > 0.0:
            raise ValueError(f"focal scale must be positive, got {scale}")
        self.focal_scale = float(scale)
        k = self.servo.scene.camera.intrinsics(self.focal_scale)
        self.intrinsics.assign(np.array([k], dtype=np.float32))

    @abstractmethod
    def render(self, state, cam_xform_w: wp.array, env_mask: wp.array, full_frame: bool = False) -> None:
        """Write `color`, `depth` and `roi` for the environments in `env_mask` (all when empty).

        `full_frame` asks for the whole image (pictures, recordings) rather than only the pixels the
        segmentation needs.
        """

    def compute(self, state, cam_xform_w: wp.array, env_mask: wp.array | None = None) -> None:
        """Fill `cue` and `pixel_count` for the environments in `env_mask` (all when None or empty)."""
        mask = self.no_mask if env_mask is None else env_mask
        self.render(state, cam_xform_w, mask)
        launch_segment_target_cues(
            self.color, self.depth, self.roi, self.intrinsics, mask, self.target_hue_deg, self.cfg, self.moments,
            self.cue, self.pixel_count,
        )


class RasterPerception(Perception):
    """Warp rasteriser of the scene's spheres, boxes and planes; draws only the target's ROI."""

    def __init__(self, servo: ServoModel, cfg: PerceptionConfig, num_envs: int, device: str):
        super().__init__(servo, cfg, num_envs, device)
        shape = (num_envs, servo.prims.count)
        self.prim_cam = wp.zeros(shape, dtype=CamPrim, device=device)  # (N, P) primitives set up per camera
        self.prim_bounds = wp.zeros(shape, dtype=wp.vec4i, device=device)  # (N, P) pixel bounds

    def render(self, state, cam_xform_w, env_mask, full_frame: bool = False) -> None:
        launch_rasterize_primitives(
            cam_xform_w, self.intrinsics, state.body_q, self.servo.bodies_per_world, self.servo.prims,
            env_mask, self.cfg.near_clip_m, full_frame, self.roi, self.prim_cam, self.prim_bounds, self.color,
            self.depth,
        )


class RaytracePerception(Perception):
    """Newton's SensorCamera: lit, shaded RGB and forward depth of the USD scene."""

    def __init__(self, servo: ServoModel, cfg: PerceptionConfig, num_envs: int, device: str):
        super().__init__(servo, cfg, num_envs, device)
        self.sensor = SensorCamera(servo.model)
        self.sensor.create_default_light()
        self.rays = None
        self._compute_rays()
        self.world_indices = wp.zeros(num_envs, dtype=wp.int32, device=device)
        self._skip = int(SensorCamera.WorldRenderFlag.DISABLE_PRESERVE)

    def _compute_rays(self) -> None:
        cam = self.servo.scene.camera
        self.rays = SensorCamera.compute_camera_rays_pinhole(
            self.width, self.height,
            focal_length=cam.focal_length_mm * self.focal_scale,
            horizontal_aperture=cam.horizontal_aperture_mm,
            vertical_aperture=cam.vertical_aperture_mm,
            out_rays=self.rays, device=self.device,
        )

    def set_focal_scale(self, scale: float) -> None:
        super().set_focal_scale(scale)
        self._compute_rays()

    def render(self, state, cam_xform_w, env_mask, full_frame: bool = False) -> None:
        model = self.servo.model
        model.bvh_refit_shapes(state)
        world_indices = None
        if env_mask.shape[0] > 0:
            launch_select_views(env_mask, self._skip, self.world_indices)
            world_indices = self.world_indices
        self.sensor.update(
            state, cam_xform_w, self.rays, color_image=self.color, forward_depth_image=self.depth,
            world_indices=world_indices,
        )
        launch_fill_full_roi(self.width, self.height, env_mask, self.roi)


PERCEPTIONS: dict[str, type[Perception]] = {"rasterised": RasterPerception, "raytraced": RaytracePerception}
"""Registry of perception implementations by `PerceptionConfig.mode`; add yours here."""


def make_perception(servo: ServoModel, cfg: PerceptionConfig, num_envs: int, device: str) -> Perception:
    if cfg.mode not in PERCEPTIONS:
        raise ValueError(f"unknown perception mode '{cfg.mode}' (choose from {', '.join(PERCEPTIONS)})")
    return PERCEPTIONS[cfg.mode](servo, cfg, num_envs, device)
