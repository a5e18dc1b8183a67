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
from newton_servo.kernels.blob_rows import RowScratch, launch_select_blob
from newton_servo.kernels.components import MAX_BLOBS
from newton_servo.kernels.cues import (
    launch_accumulate_target_moments,
    launch_finalize_cues,
    launch_mark_cues_on_target,
    launch_write_target_mask,
    target_hue_deg,
)
from newton_servo.kernels.randomize import launch_randomize_views
from newton_servo.kernels.rasterize import CamPrim, launch_project_primitives, launch_rasterize_primitives
from newton_servo.kernels.views import launch_fill_full_roi, launch_select_views
from newton_servo.sim.model import ServoModel, pack_rgb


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
        self.base_intrinsics = cam.intrinsics()
        """(fx, fy, cx, cy) [px] of the scene's camera at `focal_scale`, before any randomised focal length."""
        self.base_k = wp.array([wp.vec4(*self.base_intrinsics)], dtype=wp.vec4, device=device)
        """(1,) `base_intrinsics` on the device, which the randomised views read (inside a captured step too)."""
        self.intrinsics = wp.array([wp.vec4(*self.base_intrinsics)] * num_envs, dtype=wp.vec4, device=device)
        """(N,) each environment's intrinsics (its randomised focal length, `newton_servo.kernels.randomize`)."""
        self.target_hue_deg = target_hue_deg(servo.target_color)
        self.target_packed = pack_rgb(servo.target_color)
        self.target_scale = wp.array(np.ones(num_envs, dtype=np.float32), dtype=wp.float32, device=device)
        """(N,) each environment's target size factor (randomised; 1 otherwise)."""
        self.target_rgba = wp.array(np.full(num_envs, self.target_packed, dtype=np.uint32), dtype=wp.uint32,
                                    device=device)
        """(N,) each environment's packed target colour (its randomised hue; the scene's otherwise)."""
        self.view_level = wp.zeros(num_envs, dtype=wp.int32, device=device)
        """(N,) which of the ray tracer's focal lengths each environment renders at (0 but with a randomised one)."""
        self.focal_levels = (1.0,)
        """The focal factors the ray tracer renders at (one ray set each)."""
        self.draws = None
        shape = (num_envs, self.height, self.width)
        self.color = wp.zeros(shape, dtype=wp.uint32, device=device)  # (N, H, W) packed RGBA
        self.depth = wp.zeros(shape, dtype=wp.float32, device=device)  # (N, H, W) forward depth [m]
        self.roi = wp.zeros(num_envs, dtype=wp.vec4i, device=device)  # (N,) x0, y0, x1, y1 inclusive
        self.moments = wp.zeros(num_envs, dtype=wp.vec4, device=device)  # (N,) mask count, sum x, sum y, sum depth
        self.cue = wp.zeros(num_envs, dtype=wp.vec4, device=device)  # (N,) u, v, d, visible
        self.pixel_count = wp.zeros(num_envs, dtype=wp.int32, device=device)  # (N,)
        self.on_target = wp.zeros(num_envs, dtype=wp.float32, device=device)
        """(N,) 1 where the cue is visible and lies on the true target (its ground-truth projection; the lock)."""
        self.no_mask = wp.empty(0, dtype=wp.int32, device=device)
        self.full_frame = False
        """Draw every pixel at each step (a policy that sees the image needs them), not only the target's region."""
        self.labels = self.blobs = self.blob_rows = self.blob_count = self.track = self.track_held = None
        if cfg.blob != "merged":  # the mask's components (`newton_servo.kernels.components`)
            self.labels = wp.zeros((num_envs, self.height * self.width), dtype=wp.int32, device=device)
            self.blobs = wp.zeros((num_envs, MAX_BLOBS), dtype=wp.vec4, device=device)
            self.blob_rows = RowScratch(num_envs, self.height, device)
            """The band kernels' scratch (`newton_servo.kernels.blob_rows`, on a GPU)."""
            self.blob_count = wp.zeros(num_envs, dtype=wp.int32, device=device)
            """(N,) the mask's 8-connected components in each image (those past MAX_BLOBS included)."""
            self.track = wp.zeros(num_envs, dtype=wp.vec4, device=device)
            """(N,) `nearest`'s reference: pixel x, y, mean depth [m], pixel count (0: none yet)."""
            self.track_held = wp.zeros(num_envs, dtype=wp.int32, device=device)
            """(N,) frames the reference has been kept through a merge."""

    def write_mask(self, image: wp.array) -> None:
        """The current target-colour mask of every environment into `image` (N, 1, H, W) float32 (with `full_frame`
        on, of the whole frame)."""
        launch_write_target_mask(self.color, self.target_hue_deg, self.cfg, image)

    def set_focal_scale(self, scale: float) -> None:
        """Scale the focal length (SPEC 7.5; under any randomised one); call between steps, not inside one."""
        if not scale > 0.0:
            raise ValueError(f"focal scale must be positive, got {scale}")
        self.focal_scale = float(scale)
        self.base_intrinsics = self.servo.scene.camera.intrinsics(self.focal_scale)
        self.base_k.assign(np.array([self.base_intrinsics], dtype=np.float32))
        if self.draws is None:
            self.intrinsics.assign(np.tile(np.array(self.base_intrinsics, dtype=np.float32), (self.num_envs, 1)))
        else:
            self.randomize_views(self.no_mask)

    def randomize_from(self, draws, focal_range: tuple[float, float], focal_levels: int) -> None:
        """Draw each environment's view from `draws` ((N, len(DRAWS)), `newton_servo.kernels.randomize`) from now
        on: its focal length (at one of `focal_levels` values of `focal_range` where that is > 1), target size and
        target colour."""
        self.draws, self.focal_range, self.levels = draws, tuple(float(x) for x in focal_range), int(focal_levels)
        self.shapes = self._target_shapes()
        if self.levels > 1:
            lo, hi = self.focal_range
            self.focal_levels = tuple(lo + (hi - lo) * i / (self.levels - 1) for i in range(self.levels))

    def randomize_views(self, env_mask) -> None:
        """The drawn views of the environments in `env_mask` (empty: every one), after their draws."""
        shapes, nominal, scale, color = self.shapes
        launch_randomize_views(env_mask, self.base_k, self.draws, self.focal_range, self.levels,
                               self.servo.target_color, self.target_packed, shapes, nominal, self.intrinsics,
                               self.target_scale, self.target_rgba, self.view_level, scale, color)

    def _target_shapes(self):
        """Newton's shapes that show the target ((N, S) of each world, their nominal scales, and the model's scale
        and colour arrays) for a path that draws from them; none here."""
        d = self.device
        return (wp.zeros((0, 0), dtype=wp.int32, device=d), wp.zeros(0, dtype=wp.vec3, device=d),
                wp.zeros(0, dtype=wp.vec3, device=d), wp.zeros(0, dtype=wp.vec3, device=d))

    @abstractmethod
    def render(self, state, cam_xform_w: wp.array, env_mask: wp.array, full_frame: bool = False) -> None:
        """Write `color`, `depth` and `roi` for the environments in `env_mask` (all when empty).

        `full_frame` asks for the whole image (pictures, recordings) rather than only the pixels the
        segmentation needs.
        """

    def render_moments(self, state, cam_xform_w: wp.array, env_mask: wp.array) -> None:
        """`render`, then the moments of all target-coloured pixels (the `merged` rule) into `moments`."""
        self.render(state, cam_xform_w, env_mask)
        launch_accumulate_target_moments(self.color, self.depth, self.roi, env_mask, self.target_hue_deg, self.cfg,
                                         self.moments)

    def render_blob(self, state, cam_xform_w: wp.array, env_mask: wp.array, fresh: bool) -> None:
        """`render`, then the blob rule's chosen component's moments into `moments` (`launch_select_blob`)."""
        sv = self.servo
        self.render(state, cam_xform_w, env_mask)
        launch_select_blob(self.color, self.depth, self.roi, env_mask, self.intrinsics, self.target_hue_deg, self.cfg,
                           fresh, cam_xform_w, state.body_q, sv.bodies_per_world, sv.target_body, self.labels,
                           self.blobs, self.blob_rows, self.track, self.track_held, self.moments, self.blob_count,
                           threads=self.cfg.blob_threads)

    def compute(self, state, cam_xform_w: wp.array, env_mask: wp.array | None = None, fresh: bool = False) -> None:
        """Fill `cue` and `pixel_count` for the environments in `env_mask` (all when None or empty); `fresh`: a new
        episode's first frame, on which a `nearest` blob rule starts its track."""
        mask = self.no_mask if env_mask is None else env_mask
        sv = self.servo
        if self.labels is None:
            self.render_moments(state, cam_xform_w, mask)
        else:
            self.render_blob(state, cam_xform_w, mask, fresh)
        launch_finalize_cues(self.moments, self.intrinsics, mask, self.width, self.height, self.cfg, self.cue,
                             self.pixel_count)
        launch_mark_cues_on_target(self.cue, cam_xform_w, state.body_q, sv.bodies_per_world, sv.target_body,
                                   self.intrinsics, self.target_scale, sv.target_radius_m, mask, self.width,
                                   self.height, self.on_target)


class RasterPerception(Perception):
    """Warp rasteriser of the scene's spheres, boxes and planes; draws only the target's ROI."""

    def __init__(self, servo: ServoModel, cfg: PerceptionConfig, num_envs: int, device: str):
        super().__init__(servo, cfg, num_envs, device)
        shape = (num_envs, servo.prims.count)
        self.prim_cam = wp.zeros(shape, dtype=CamPrim, device=device)  # (N, P) primitives set up per camera
        self.prim_bounds = wp.zeros(shape, dtype=wp.vec4i, device=device)  # (N, P) pixel bounds
        self.by_rows = wp.get_device(device).is_cuda  # the blob rules' kernels (`launch_select_blob`'s choice)

    def render(self, state, cam_xform_w, env_mask, full_frame: bool = False) -> None:
        launch_rasterize_primitives(
            cam_xform_w, self.intrinsics, state.body_q, self.servo.bodies_per_world, self.servo.prims,
            self.target_scale, self.target_rgba, env_mask, self.cfg.near_clip_m, full_frame or self.full_frame, self.roi, self.prim_cam,
            self.prim_bounds, self.color, self.depth,
        )


    def render_moments(self, state, cam_xform_w, env_mask) -> None:
        """The frame and its target moments in one pass (`rasterize_rows` with `moments`; equal to `render` then the
        moments kernel, bit for bit)."""
        sv = self.servo
        launch_rasterize_primitives(
            cam_xform_w, self.intrinsics, state.body_q, sv.bodies_per_world, sv.prims, self.target_scale,
            self.target_rgba, env_mask, self.cfg.near_clip_m, self.full_frame, self.roi, self.prim_cam,
            self.prim_bounds, self.color, self.depth, self.moments, self.target_hue_deg, self.cfg,
        )

    def render_blob(self, state, cam_xform_w, env_mask, fresh: bool) -> None:
        """The blob kernels draw the frame as they label it (`launch_select_blob` with the projected primitives): one
        thread per environment on a CPU (equal to `render` then the blob kernel, bit for bit), by bands on a GPU (the
        same frame and components; tests/sim/test_cues.py runs them on the CPU against the CPU's)."""
        sv = self.servo
        launch_project_primitives(
            cam_xform_w, self.intrinsics, state.body_q, sv.bodies_per_world, sv.prims, self.target_scale,
            self.target_rgba, env_mask, self.cfg.near_clip_m, self.full_frame, self.roi, self.prim_cam,
            self.prim_bounds, self.height, self.width,
        )
        launch_select_blob(
            self.color, self.depth, self.roi, env_mask, self.intrinsics, self.target_hue_deg, self.cfg, fresh,
            cam_xform_w, state.body_q, sv.bodies_per_world, sv.target_body, self.labels, self.blobs, self.blob_rows,
            self.track, self.track_held, self.moments, self.blob_count, by_rows=self.by_rows,
            threads=self.cfg.blob_threads, prim_cam=self.prim_cam, prim_bounds=self.prim_bounds,
            near_clip=self.cfg.near_clip_m,
        )


class RaytracePerception(Perception):
    """Newton's SensorCamera: lit, shaded RGB and forward depth of the USD scene."""

    def __init__(self, servo: ServoModel, cfg: PerceptionConfig, num_envs: int, device: str):
        super().__init__(servo, cfg, num_envs, device)
        self.sensor = SensorCamera(servo.model)
        self.sensor.create_default_light()
        self.rays = []
        self._compute_rays()
        self.world_indices = wp.zeros(num_envs, dtype=wp.int32, device=device)
        self._skip = int(SensorCamera.WorldRenderFlag.DISABLE_PRESERVE)

    def _compute_rays(self) -> None:
        """One ray set per focal level (one without a randomised focal length)."""
        cam = self.servo.scene.camera
        self.rays = [SensorCamera.compute_camera_rays_pinhole(
            self.width, self.height,
            focal_length=cam.focal_length_mm * self.focal_scale * level,
            horizontal_aperture=cam.horizontal_aperture_mm,
            vertical_aperture=cam.vertical_aperture_mm,
            out_rays=self.rays[i] if i < len(self.rays) else None, device=self.device,
        ) for i, level in enumerate(self.focal_levels)]

    def set_focal_scale(self, scale: float) -> None:
        super().set_focal_scale(scale)
        self._compute_rays()

    def randomize_from(self, draws, focal_range, focal_levels) -> None:
        super().randomize_from(draws, focal_range, focal_levels)
        self._compute_rays()

    def _target_shapes(self):
        sv, model, d = self.servo, self.servo.model, self.device  # each world's copies of the target's shapes
        body = model.shape_body.numpy()
        shapes = np.stack([np.flatnonzero(body == w * sv.bodies_per_world + sv.target_body)
                           for w in range(self.num_envs)]).astype(np.int32)
        nominal = model.shape_scale.numpy()[shapes[0]]
        return (wp.array(shapes, dtype=wp.int32, device=d), wp.array(nominal, dtype=wp.vec3, device=d),
                model.shape_scale, model.shape_color)

    def render(self, state, cam_xform_w, env_mask, full_frame: bool = False) -> None:
        model = self.servo.model
        model.bvh_refit_shapes(state)
        levels = len(self.rays) > 1
        for level, rays in enumerate(self.rays):
            world_indices = None
            if env_mask.shape[0] > 0 or levels:
                launch_select_views(env_mask, self.view_level if levels else self.no_mask, level, self._skip,
                                    self.world_indices)
                world_indices = self.world_indices
            self.sensor.update(
                state, cam_xform_w, rays, color_image=self.color, forward_depth_image=self.depth,
                world_indices=world_indices,
            )
        launch_fill_full_roi(self.width, self.height, env_mask, self.roi)


PERCEPTIONS: dict[str, type[Perception]] = {"rasterised": RasterPerception, "raytraced": RaytracePerception}
"""Registry of perception implementations by `PerceptionConfig.mode`; add yours here."""


def make_perception(servo: ServoModel, cfg: PerceptionConfig, num_envs: int, device: str) -> Perception:
    if cfg.mode not in PERCEPTIONS:
        raise ValueError(f"unknown perception mode '{cfg.mode}' (choose from {', '.join(PERCEPTIONS)})")
    return PERCEPTIONS[cfg.mode](servo, cfg, num_envs, device)
