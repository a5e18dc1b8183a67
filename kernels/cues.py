"""Colour segmentation and image moments -> the compact cue (u, v, d, visible) (SPEC 2).

The same kernel serves both perception paths: the rasterised buffers (flat colours, ROI only) and the
lit, shaded RGB and forward depth of Newton's SensorCamera (whole frame). Segmentation is on hue and
chroma, not on an exact colour, so shading does not break it.

    u = (x_t - c_x) / W        v = (y_t - c_y) / H        d = mean mask depth / depth_range
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp


def rows_per_env(device, height: int) -> int:
    """Threads per environment of the row kernels: every row its own thread on a GPU, one loop on a CPU."""
    return height if wp.get_device(device).is_cuda else 1


RASTER_THREADS = 1 << 20
"""On a GPU, how many rasteriser threads a frame of every environment may take in all: one per image row while that
is at most this many, else fewer an environment (at least 8), each drawing every R-th row of its region. Measured on
one H200 (2026-12-22, R forced per run, `merged`; `results/gpu_h200_2026-12-22_rows/` and `_join/rrows.json`): at
262,144 environments 8 threads an environment ran 97.0 M env-steps/s against 79.0-79.2 M with one a row (48) and
85.7 M with 4; at 65,536, 16 ran 84.2 M against 78.7 M with 32, 73.9 M with 48 and 72.4 M with 8; at 16,384 and
4,096 one a row stays best (52.7-52.9 M against 52.1 M with 32 and 48.4 M with 16; 21.9 M against 14.7 M with 8).
This limit gives the best measured R at each of those counts; counts between are not measured."""


def raster_threads(height: int, num_envs: int) -> int:
    """Rasteriser threads per environment on a GPU (`RASTER_THREADS`)."""
    return min(height, max(8, -(-RASTER_THREADS // max(num_envs, 1))))


@wp.func
def matches_target(rgba: wp.uint32, target_hue_deg: float, hue_tol_deg: float, min_chroma: float) -> bool:
    """Whether a packed 0xAABBGGRR pixel has the target's HSV hue (within tolerance) and enough chroma.

    Division-free: with chroma c = max - min, HSV hue h satisfies h c = 60 (g - b) (red sector),
    60 (b - r) + 120 c (green) or 60 (r - g) + 240 c (blue), so |h - h_t| <= tol is tested as
    |h c - h_t c| <= tol c, wrapped at 360 c. Colour channels stay in [0, 255].
    """
    r = float(rgba & wp.uint32(255))
    g = float((rgba >> wp.uint32(8)) & wp.uint32(255))
    b = float((rgba >> wp.uint32(16)) & wp.uint32(255))
    mx = wp.max(r, wp.max(g, b))
    mn = wp.min(r, wp.min(g, b))
    c = mx - mn
    if c <= 0.0 or c < min_chroma * 255.0:
        return False
    hc = float(0.0)
    if mx == r:
        hc = 60.0 * (g - b)
        if hc < 0.0:
            hc = hc + 360.0 * c
    elif mx == g:
        hc = 60.0 * (b - r) + 120.0 * c
    else:
        hc = 60.0 * (r - g) + 240.0 * c
    dh = wp.abs(hc - target_hue_deg * c)
    dh = wp.min(dh, 360.0 * c - dh)
    return dh <= hue_tol_deg * c


@wp.kernel
def accumulate_target_moments(
    color: wp.array3d[wp.uint32],
    depth: wp.array3d[wp.float32],
    roi: wp.array[wp.vec4i],
    env_mask: wp.array[wp.int32],
    target_hue_deg: float,
    hue_tol_deg: float,
    min_chroma: float,
    row_stride: int,
    # outputs
    moments: wp.array[wp.vec4],
):
    """Thread (env, r) segments the ROI rows r, r + R, ...: adds (count, sum x, sum y, sum depth) of its
    mask pixels to `moments[env]` (zeroed beforehand). R = H on a GPU, 1 on a CPU."""
    env, r = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    box = roi[env]
    n = float(0.0)
    sx = float(0.0)
    sy = float(0.0)
    sd = float(0.0)
    prev = wp.uint32(0)
    prev_match = bool(False)  # colour 0 (nothing drawn) never matches
    for j in range(box[1] + r, box[3] + 1, row_stride):
        for i in range(box[0], box[2] + 1):
            c = color[env, j, i]
            if c != prev:  # neighbouring pixels mostly share a colour: test each new one once
                prev = c
                prev_match = matches_target(c, target_hue_deg, hue_tol_deg, min_chroma)
            if prev_match:
                n += 1.0
                sx += float(i) + 0.5
                sy += float(j) + 0.5
                sd += depth[env, j, i]
    if n > 0.0:
        wp.atomic_add(moments, env, wp.vec4(n, sx, sy, sd))


@wp.kernel
def finalize_cues(
    moments: wp.array[wp.vec4],
    intrinsics: wp.array[wp.vec4],
    env_mask: wp.array[wp.int32],
    width: int,
    height: int,
    min_visible_px: int,
    depth_range_m: float,
    # outputs
    cue: wp.array[wp.vec4],
    pixel_count: wp.array[wp.int32],
):
    """Mask moments -> cue = (u, v, d, visible), zero when fewer than `min_visible_px` pixels."""
    env = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    m = moments[env]
    n = int(m[0] + 0.5)
    pixel_count[env] = n
    if n >= min_visible_px:
        k = intrinsics[env]
        inv_n = 1.0 / m[0]
        cue[env] = wp.vec4(
            (m[1] * inv_n - k[2]) / float(width), (m[2] * inv_n - k[3]) / float(height), m[3] * inv_n / depth_range_m, 1.0
        )
    else:
        cue[env] = wp.vec4(0.0, 0.0, 0.0, 0.0)


@wp.kernel
def write_target_mask(
    color: wp.array3d[wp.uint32],
    target_hue_deg: float,
    hue_tol_deg: float,
    min_chroma: float,
    # outputs
    image: wp.array4d[wp.float32],
):
    """The target-colour mask as an image (N, 1, H, W) of 0 / 1, for a policy that sees pixels (issue 27's CNN)."""
    env, j, i = wp.tid()
    m = float(0.0)
    if matches_target(color[env, j, i], target_hue_deg, hue_tol_deg, min_chroma):
        m = 1.0
    image[env, 0, j, i] = m


@wp.func
def project_target_centre(cam_xform_w: wp.transform, target_pos_w: wp.vec3, k: wp.vec4) -> wp.vec3:
    """The target centre's ground-truth projection: pixel x, y and forward depth z [m] (x, y are 0 where z <= 0)."""
    p = wp.transform_point(wp.transform_inverse(cam_xform_w), target_pos_w)
    z = -p[2]
    if z <= 0.0:
        return wp.vec3(0.0, 0.0, z)
    return wp.vec3(k[2] + k[0] * p[0] / z, k[3] - k[1] * p[1] / z, z)


@wp.kernel
def mark_cues_on_target(
    cue: wp.array[wp.vec4],
    cam_xform_w: wp.array[wp.transform],
    body_q: wp.array[wp.transform],
    bodies_per_world: int,
    target_body: int,
    intrinsics: wp.array[wp.vec4],
    target_scale: wp.array[wp.float32],
    target_radius_m: float,
    env_mask: wp.array[wp.int32],
    width: int,
    height: int,
    # outputs
    on_target: wp.array[wp.float32],
):
    """1 where the cue is visible and its centroid lies on the true target: inside the ellipse its bounding sphere
    (radius R = `target_radius_m` x the environment's size factor) projects to, whose centre is the target centre's
    ground-truth projection and whose semi-axes are f R / sqrt(z^2 - R^2) (z its forward depth); 0 elsewhere."""
    env = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    c = cue[env]
    on_target[env] = 0.0
    if c[3] <= 0.5:
        return
    k = intrinsics[env]
    target_w = wp.transform_get_translation(body_q[env * bodies_per_world + target_body])
    q = project_target_centre(cam_xform_w[env], target_w, k)
    z = q[2]
    r = target_radius_m * target_scale[env]
    if z <= r:
        return
    s = 1.0 / wp.sqrt(z * z - r * r)
    dx = (c[0] * float(width) + k[2] - q[0]) / (k[0] * r * s)
    dy = (c[1] * float(height) + k[3] - q[1]) / (k[1] * r * s)
    if dx * dx + dy * dy <= 1.0:
        on_target[env] = 1.0


def launch_mark_cues_on_target(cue, cam_xform_w, body_q, bodies_per_world: int, target_body: int, intrinsics,
                               target_scale, target_radius_m: float, env_mask, width: int, height: int,
                               on_target) -> None:
    """Launcher of `mark_cues_on_target` (after the cue)."""
    wp.launch(mark_cues_on_target, dim=cue.shape[0],
              inputs=[cue, cam_xform_w, body_q, int(bodies_per_world), int(target_body), intrinsics, target_scale,
                      float(target_radius_m), env_mask, int(width), int(height)],
              outputs=[on_target], device=cue.device)


def launch_write_target_mask(color, target_hue_deg, pcfg, image) -> None:
    """Launcher of `write_target_mask` over every pixel of every environment."""
    wp.launch(write_target_mask, dim=color.shape, inputs=[color, float(target_hue_deg), float(pcfg.hue_tolerance_deg),
                                                         float(pcfg.min_chroma)], outputs=[image], device=color.device)


def launch_accumulate_target_moments(color, depth, roi, env_mask, target_hue_deg, pcfg, moments):
    """Launcher of `accumulate_target_moments` (into `moments`, zeroed first); `pcfg` is a `PerceptionConfig`."""
    n, height, width = color.shape
    dev = color.device
    moments.zero_()
    wp.launch(
        accumulate_target_moments, dim=(n, rows_per_env(dev, height)),
        inputs=[color, depth, roi, env_mask, float(target_hue_deg), float(pcfg.hue_tolerance_deg),
                float(pcfg.min_chroma), rows_per_env(dev, height)],
        outputs=[moments], device=dev,
    )


def launch_finalize_cues(moments, intrinsics, env_mask, width: int, height: int, pcfg, cue, pixel_count) -> None:
    """Launcher of `finalize_cues` (after the mask's moments: all of them, or one blob's)."""
    wp.launch(
        finalize_cues, dim=moments.shape[0],
        inputs=[moments, intrinsics, env_mask, width, height, int(pcfg.min_visible_px), float(pcfg.depth_range_m)],
        outputs=[cue, pixel_count], device=moments.device,
    )


def hue_chroma_np(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """HSV hue [deg, 0..360) and chroma (max - min) of (..., 3) colours in [0, 1]."""
    rgb = np.asarray(rgb, dtype=np.float64)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    mx = rgb.max(axis=-1)
    mn = rgb.min(axis=-1)
    c = mx - mn
    safe = np.where(c > 0, c, 1.0)
    h = np.where(
        mx == r, 60.0 * (g - b) / safe, np.where(mx == g, 60.0 * ((b - r) / safe + 2.0), 60.0 * ((r - g) / safe + 4.0))
    )
    h = np.where(c > 0, np.mod(h, 360.0), 0.0)
    return h, c


def color_matches_target(rgb, target_rgb, hue_tol_deg: float, min_chroma: float) -> np.ndarray:
    """NumPy reference of `matches_target` (colours in [0, 1])."""
    h, c = hue_chroma_np(rgb)
    c = np.where(c > 0, c, -1.0)
    th, _ = hue_chroma_np(np.asarray(target_rgb, dtype=np.float64))
    dh = np.abs(h - th)
    dh = np.minimum(dh, 360.0 - dh)
    return (c >= min_chroma) & (dh <= hue_tol_deg)


def target_hue_deg(target_rgb) -> float:
    """Hue of the target colour [deg]."""
    h, _ = hue_chroma_np(np.asarray(target_rgb, dtype=np.float64))
    return float(h) if not math.isnan(float(h)) else 0.0
