"""Rasterise each world's coloured primitives into its low-resolution colour and depth buffers.

Per environment, only the pixels that a target-coloured primitive can cover are drawn: the region of
interest (ROI) is the union of the exact image-space bounds of those primitives' bounding spheres.
`project_primitives` (one thread per environment) moves every primitive of the world (spheres,
boxes, planes) into the camera frame once and bounds it in pixels; `rasterize_rows` then gives each
ROI pixel the nearest primitive whose bounds contain it, so an occluder of another colour hides the
target. On a GPU every image row is its own thread (a thread per environment would serialise the
memory traffic of its whole ROI); on a CPU one thread loops over an environment's rows. Pixels
outside the ROI are left as they were; `roi_full` draws the whole frame (for pictures and tests).

Camera frame (USD / SensorCamera convention): x right, y up, looking along -z. Image rows grow down,
pixel (i, j) has its centre at (i + 0.5, j + 0.5), and the ray through it is
d_c = ((i + 0.5 - cx) / fx, -(j + 0.5 - cy) / fy, -1), so a hit's ray parameter t is its forward depth.
"""

from __future__ import annotations

import warp as wp

from newton_servo.kernels.cues import matches_target, raster_threads

PRIM_SPHERE = wp.constant(0)
PRIM_BOX = wp.constant(1)
PRIM_PLANE = wp.constant(2)

NO_HIT = wp.constant(1.0e10)
KIND_INFINITE_PLANE = wp.constant(3)


@wp.struct
class CamPrim:
    """A primitive in one camera's frame, set up so that a pixel's ray test is a few multiply-adds.

    A ray is t d with d = (dx, dy, -1) from the camera origin; in the primitive's frame it is
    o_l + t d_l with d_l = dx ex + dy ey - ez (ex, ey, ez: the camera axes in the primitive frame).
    """

    kind: int  # PRIM_SPHERE, PRIM_BOX, PRIM_PLANE, or KIND_INFINITE_PLANE
    c: wp.vec3  # sphere centre / plane normal n (camera frame)
    s: float  # sphere |c|^2 - r^2 / plane n . p
    o_l: wp.vec3
    ex: wp.vec3
    ey: wp.vec3
    ez: wp.vec3
    size: wp.vec3  # radius / half extents as this environment draws it (the target's randomised size)
    color: wp.uint32  # packed RGBA as this environment draws it (the target's randomised colour)


@wp.func
def intersect_sphere(o: wp.vec3, d: wp.vec3, c: wp.vec3, r: float, t_min: float) -> float:
    """Smallest ray parameter t > t_min where o + t d meets the sphere, NO_HIT otherwise."""
    oc = o - c
    a = wp.dot(d, d)
    b = wp.dot(oc, d)
    cc = wp.dot(oc, oc) - r * r
    disc = b * b - a * cc
    if disc < 0.0:
        return NO_HIT
    s = wp.sqrt(disc)
    t = (-b - s) / a
    if t > t_min:
        return t
    t = (-b + s) / a
    if t > t_min:
        return t
    return NO_HIT


@wp.func
def intersect_box(o_l: wp.vec3, d_l: wp.vec3, half: wp.vec3, t_min: float) -> float:
    """Slab test in the box frame; the nearest t > t_min on the box surface, NO_HIT otherwise."""
    t0 = float(-1.0e30)
    t1 = float(1.0e30)
    for k in range(3):
        if wp.abs(d_l[k]) < 1.0e-12:
            if wp.abs(o_l[k]) > half[k]:
                return NO_HIT
        else:
            inv = 1.0 / d_l[k]
            ta = (-half[k] - o_l[k]) * inv
            tb = (half[k] - o_l[k]) * inv
            t0 = wp.max(t0, wp.min(ta, tb))
            t1 = wp.min(t1, wp.max(ta, tb))
    if t0 > t1:
        return NO_HIT
    if t0 > t_min:
        return t0
    if t1 > t_min:
        return t1
    return NO_HIT


@wp.func
def intersect_plane(o_l: wp.vec3, d_l: wp.vec3, half: wp.vec3, t_min: float) -> float:
    """Plane z = 0 of its frame, both sides; half extents of 0 mean infinite."""
    if wp.abs(d_l[2]) < 1.0e-12:
        return NO_HIT
    t = -o_l[2] / d_l[2]
    if t <= t_min:
        return NO_HIT
    p = o_l + t * d_l
    if half[0] > 0.0 and wp.abs(p[0]) > half[0]:
        return NO_HIT
    if half[1] > 0.0 and wp.abs(p[1]) > half[1]:
        return NO_HIT
    return t


@wp.func
def prim_world_xform(
    body_q: wp.array[wp.transform], world_body0: int, body: int, xform: wp.transform
) -> wp.transform:
    if body < 0:
        return xform
    return wp.transform_multiply(body_q[world_body0 + body], xform)


@wp.func
def tangent_extent(a: float, z: float, r: float) -> wp.vec2:
    """Slopes k = a'/z' of the two lines through the origin tangent to the circle at (a, z), radius r.

    From |a - k z| = r sqrt(1 + k^2): k = (a z -/+ r sqrt(a^2 + z^2 - r^2)) / (z^2 - r^2), for z > r.
    """
    s = r * wp.sqrt(wp.max(a * a + z * z - r * r, 0.0))
    inv = 1.0 / (z * z - r * r)
    return wp.vec2((a * z - s) * inv, (a * z + s) * inv)


@wp.func
def sphere_inside_plane(a: float, z: float, r: float, t: float) -> bool:
    """Whether a sphere (lateral coordinate a, forward depth z, radius r) reaches the inner side of the
    frustum plane a = -z t through the camera origin (t: tangent of the half field of view there)."""
    return (a + z * t) / wp.sqrt(1.0 + t * t) >= -r


@wp.func
def project_bounds(c: wp.vec3, r: float, k: wp.vec4, width: int, height: int, near_clip: float) -> wp.vec4i:
    """Pixels (x0, y0, x1, y1), inclusive, whose centres can see a sphere at c (camera frame) of radius r.

    Exact bounds of the projected sphere; the whole frame when the sphere reaches the near plane and
    an empty box (x1 < x0) when it lies wholly behind it.
    """
    z = -c[2]
    if z + r <= near_clip:
        return wp.vec4i(0, 0, -1, -1)
    # outside one of the four side planes of the view frustum: nowhere in the image
    if not (sphere_inside_plane(c[0], z, r, k[2] / k[0]) and sphere_inside_plane(-c[0], z, r, (float(width) - k[2]) / k[0])
            and sphere_inside_plane(-c[1], z, r, k[3] / k[1])
            and sphere_inside_plane(c[1], z, r, (float(height) - k[3]) / k[1])):
        return wp.vec4i(0, 0, -1, -1)
    if z - r <= near_clip:
        return wp.vec4i(0, 0, width - 1, height - 1)
    tx = tangent_extent(c[0], z, r)
    ty = tangent_extent(c[1], z, r)
    # pixel i is drawn when its centre i + 0.5 lies inside the projected bounds
    x0 = wp.max(int(wp.ceil(k[2] + k[0] * tx[0] - 0.5)), 0)
    x1 = wp.min(int(wp.floor(k[2] + k[0] * tx[1] - 0.5)), width - 1)
    y0 = wp.max(int(wp.ceil(k[3] - k[1] * ty[1] - 0.5)), 0)
    y1 = wp.min(int(wp.floor(k[3] - k[1] * ty[0] - 0.5)), height - 1)
    return wp.vec4i(x0, y0, x1, y1)


@wp.func
def bound_radius(kind: int, size: wp.vec3) -> float:
    if kind == PRIM_BOX:
        return wp.length(size)
    return size[0]


@wp.kernel
def project_primitives(
    cam_xform_w: wp.array[wp.transform],
    intrinsics: wp.array[wp.vec4],
    body_q: wp.array[wp.transform],
    bodies_per_world: int,
    prim_kind: wp.array[wp.int32],
    prim_body: wp.array[wp.int32],
    prim_xform: wp.array[wp.transform],
    prim_size: wp.array[wp.vec3],
    prim_color: wp.array[wp.uint32],
    prim_candidate: wp.array[wp.int32],
    prim_target: wp.array[wp.int32],
    target_scale: wp.array[wp.float32],
    target_color: wp.array[wp.uint32],
    env_mask: wp.array[wp.int32],
    near_clip: float,
    roi_full: int,
    height: int,
    width: int,
    # outputs
    roi: wp.array[wp.vec4i],
    prim_cam: wp.array2d[CamPrim],
    prim_bounds: wp.array2d[wp.vec4i],
):
    """One thread per environment: each primitive's pose in the camera frame and its pixel bounds
    within the ROI, which is the union of the target-coloured primitives' bounds (empty if none). The target's
    primitives (`prim_target`) take this environment's size factor and colour (`target_scale`, `target_color`)."""
    env = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    k = intrinsics[env]
    cam_inv = wp.transform_inverse(cam_xform_w[env])
    world_body0 = env * bodies_per_world
    valid = True
    for c in range(7):
        if not wp.isfinite(cam_inv[c]):
            valid = False
    box = wp.vec4i(width, height, -1, -1)
    if not valid:
        roi[env] = box
        return
    if roi_full != 0:
        box = wp.vec4i(0, 0, width - 1, height - 1)
    for p in range(prim_kind.shape[0]):
        X = wp.transform_multiply(cam_inv, prim_world_xform(body_q, world_body0, prim_body[p], prim_xform[p]))
        size = prim_size[p]
        rgba = prim_color[p]
        if prim_target[p] != 0:
            size = size * target_scale[env]
            rgba = target_color[env]
        cp = camera_primitive(prim_kind[p], size, X)
        cp.color = rgba
        prim_cam[env, p] = cp
        b = wp.vec4i(0, 0, width - 1, height - 1)
        if prim_kind[p] != PRIM_PLANE:
            b = project_bounds(wp.transform_get_translation(X), bound_radius(prim_kind[p], size), k,
                               width, height, near_clip)
        prim_bounds[env, p] = b
        if roi_full == 0 and prim_candidate[p] != 0 and b[2] >= b[0] and b[3] >= b[1]:
            box = wp.vec4i(wp.min(box[0], b[0]), wp.min(box[1], b[1]), wp.max(box[2], b[2]), wp.max(box[3], b[3]))
    roi[env] = box


@wp.func
def camera_primitive(kind: int, size: wp.vec3, X: wp.transform) -> CamPrim:
    """Set up a primitive posed X in the camera frame for per-pixel ray tests."""
    cp = CamPrim()
    c_c = wp.transform_get_translation(X)
    q_c = wp.transform_get_rotation(X)
    cp.kind = kind
    cp.c = c_c
    cp.s = wp.dot(c_c, c_c) - size[0] * size[0]
    if kind == PRIM_PLANE and size[0] <= 0.0 and size[1] <= 0.0:
        cp.kind = KIND_INFINITE_PLANE
        cp.c = wp.quat_rotate(q_c, wp.vec3(0.0, 0.0, 1.0))
        cp.s = wp.dot(cp.c, c_c)
    cp.o_l = wp.quat_rotate_inv(q_c, -c_c)
    cp.ex = wp.quat_rotate_inv(q_c, wp.vec3(1.0, 0.0, 0.0))
    cp.ey = wp.quat_rotate_inv(q_c, wp.vec3(0.0, 1.0, 0.0))
    cp.ez = wp.quat_rotate_inv(q_c, wp.vec3(0.0, 0.0, 1.0))
    cp.size = size
    return cp


@wp.func
def intersect_camera_primitive(cp: CamPrim, dx: float, dy: float, near_clip: float) -> float:
    """Forward depth t > near_clip of the ray t (dx, dy, -1) to the primitive, NO_HIT if it misses."""
    t = NO_HIT
    if cp.kind == PRIM_SPHERE:
        dd = dx * dx + dy * dy + 1.0
        cd = cp.c[0] * dx + cp.c[1] * dy - cp.c[2]
        disc = cd * cd - dd * cp.s
        if disc >= 0.0:
            sq = wp.sqrt(disc)
            t = (cd - sq) / dd
            if t <= near_clip:
                t = (cd + sq) / dd
                if t <= near_clip:
                    t = NO_HIT
    elif cp.kind == KIND_INFINITE_PLANE:
        nd = cp.c[0] * dx + cp.c[1] * dy - cp.c[2]
        if wp.abs(nd) > 1.0e-12:
            t = cp.s / nd
            if t <= near_clip:
                t = NO_HIT
    else:
        d_l = dx * cp.ex + dy * cp.ey - cp.ez
        if cp.kind == PRIM_BOX:
            t = intersect_box(cp.o_l, d_l, cp.size, near_clip)
        else:
            t = intersect_plane(cp.o_l, d_l, cp.size, near_clip)
    return t


@wp.func
def nearest_primitive(prim_cam: wp.array2d[CamPrim], prim_bounds: wp.array2d[wp.vec4i], env: int, n_prims: int,
                      i: int, j: int, dx: float, dy: float, near_clip: float):
    """Pixel (i, j)'s nearest primitive of `env` among those whose bounds hold it: (forward depth, index), or
    (NO_HIT, -1) where none is hit."""
    best_t = NO_HIT
    best_p = int(-1)
    for p in range(n_prims):
        b = prim_bounds[env, p]
        if i >= b[0] and i <= b[2] and j >= b[1] and j <= b[3]:
            t = intersect_camera_primitive(prim_cam[env, p], dx, dy, near_clip)
            if t < best_t:
                best_t = t
                best_p = p
    return best_t, best_p


@wp.kernel
def rasterize_rows(
    intrinsics: wp.array[wp.vec4],
    prim_kind: wp.array[wp.int32],
    prim_cam: wp.array2d[CamPrim],
    prim_bounds: wp.array2d[wp.vec4i],
    roi: wp.array[wp.vec4i],
    env_mask: wp.array[wp.int32],
    near_clip: float,
    row_stride: int,
    target_hue_deg: float,
    hue_tol_deg: float,
    min_chroma: float,
    # outputs
    color: wp.array3d[wp.uint32],
    depth: wp.array3d[wp.float32],
    moments: wp.array[wp.vec4],
):
    """Thread (env, r) draws the ROI rows r, r + R, ... (R threads per env): each pixel's nearest
    primitive, colour 0 and depth 0 where there is none. R = H on a GPU, 1 on a CPU. With `moments` (not empty,
    zeroed beforehand) it also adds its target-coloured pixels' (count, sum x, sum y, sum depth) to `moments[env]`,
    as `accumulate_target_moments` does on the finished frame: the same pixels in the same order, the colour tested
    once per run of one primitive's pixels."""
    env, r = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    box = roi[env]
    k = intrinsics[env]
    inv_fx = 1.0 / k[0]
    inv_fy = 1.0 / k[1]
    n_prims = prim_kind.shape[0]
    segment = moments.shape[0] > 0
    n = float(0.0)
    sx = float(0.0)
    sy = float(0.0)
    sd = float(0.0)
    prev_p = int(-1)
    prev_match = bool(False)
    for j in range(box[1] + r, box[3] + 1, row_stride):
        dy = -(float(j) + 0.5 - k[3]) * inv_fy
        for i in range(box[0], box[2] + 1):
            dx = (float(i) + 0.5 - k[2]) * inv_fx
            best_t, best_p = nearest_primitive(prim_cam, prim_bounds, env, n_prims, i, j, dx, dy, near_clip)
            if best_p >= 0:
                c = prim_cam[env, best_p].color
                color[env, j, i] = c
                depth[env, j, i] = best_t
                if segment:
                    if best_p != prev_p:  # neighbouring pixels mostly show one primitive: test its colour once
                        prev_p = best_p
                        prev_match = matches_target(c, target_hue_deg, hue_tol_deg, min_chroma)
                    if prev_match:
                        n += 1.0
                        sx += float(i) + 0.5
                        sy += float(j) + 0.5
                        sd += best_t
            else:
                color[env, j, i] = wp.uint32(0)
                depth[env, j, i] = 0.0
    if n > 0.0:
        wp.atomic_add(moments, env, wp.vec4(n, sx, sy, sd))


def launch_project_primitives(
    cam_xform_w, intrinsics, body_q, bodies_per_world, prims, target_scale, target_color, env_mask, near_clip,
    roi_full, roi, prim_cam, prim_bounds, height: int, width: int
):
    """Launcher of `project_primitives` (the first half of a rasterised frame)."""
    wp.launch(
        project_primitives, dim=roi.shape[0],
        inputs=[cam_xform_w, intrinsics, body_q, bodies_per_world, prims.kind, prims.body, prims.xform, prims.size,
                prims.color, prims.candidate, prims.target, target_scale, target_color, env_mask, float(near_clip),
                int(roi_full), height, width],
        outputs=[roi, prim_cam, prim_bounds], device=roi.device,
    )


def launch_rasterize_primitives(
    cam_xform_w, intrinsics, body_q, bodies_per_world, prims, target_scale, target_color, env_mask, near_clip,
    roi_full, roi, prim_cam, prim_bounds, color, depth, moments=None, target_hue_deg: float = 0.0, pcfg=None,
    threads: int | None = None
):
    """Launcher of `project_primitives` then `rasterize_rows`; `intrinsics`, `target_scale` and `target_color` are
    per environment (N,). With `moments` (zeroed here) the target's moments too, by `target_hue_deg` and the
    `PerceptionConfig` `pcfg`'s colour test. Threads per environment: `threads`, else `raster_threads` on a GPU and
    one on a CPU."""
    n, height, width = color.shape
    dev = color.device
    launch_project_primitives(cam_xform_w, intrinsics, body_q, bodies_per_world, prims, target_scale, target_color,
                              env_mask, near_clip, roi_full, roi, prim_cam, prim_bounds, height, width)
    hue_tol, chroma = 0.0, 0.0
    if moments is not None:
        moments.zero_()
        hue_tol, chroma = float(pcfg.hue_tolerance_deg), float(pcfg.min_chroma)
    if threads is None:
        threads = raster_threads(height, n) if wp.get_device(dev).is_cuda else 1
    wp.launch(
        rasterize_rows, dim=(n, threads),
        inputs=[intrinsics, prims.kind, prim_cam, prim_bounds, roi, env_mask, float(near_clip), threads,
                float(target_hue_deg), hue_tol, chroma],
        outputs=[color, depth, moments], device=dev,
    )
