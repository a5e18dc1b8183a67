"""Rasterise each world's coloured primitives into its low-resolution colour and depth buffers.

Per environment, only the pixels that a target-coloured primitive can cover are drawn: the region of
interest (ROI) is the union of the exact image-space bounds of those primitives' bounding spheres.
Every primitive of the world (spheres, boxes, planes) is then drawn into the ROI, each over its own
projected bounds, with a depth test, so the nearest surface wins and an occluder of another colour
hides the target. Each primitive is moved into the camera frame once, so a pixel costs one ray
test per primitive. Pixels outside the ROI are left as they were; `roi_full` draws the whole frame
(for pictures and tests).

Camera frame (USD / SensorCamera convention): x right, y up, looking along -z. Image rows grow down,
pixel (i, j) has its centre at (i + 0.5, j + 0.5), and the ray through it is
d_c = ((i + 0.5 - cx) / fx, -(j + 0.5 - cy) / fy, -1), so a hit's ray parameter t is its forward depth.
"""

from __future__ import annotations

import warp as wp

PRIM_SPHERE = wp.constant(0)
PRIM_BOX = wp.constant(1)
PRIM_PLANE = wp.constant(2)

NO_HIT = wp.constant(1.0e10)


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
def project_bounds(c: wp.vec3, r: float, k: wp.vec4, width: int, height: int, near_clip: float) -> wp.vec4i:
    """Pixels (x0, y0, x1, y1), inclusive, whose centres can see a sphere at c (camera frame) of radius r.

    Exact bounds of the projected sphere; the whole frame when the sphere reaches the near plane and
    an empty box (x1 < x0) when it lies wholly behind it.
    """
    z = -c[2]
    if z + r <= near_clip:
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
def depth_test_write(
    color: wp.array3d[wp.uint32], depth: wp.array3d[wp.float32], env: int, j: int, i: int, t: float, rgba: wp.uint32
):
    """Keep the nearer surface: depth 0 means nothing drawn yet."""
    old = depth[env, j, i]
    if old == 0.0 or t < old:
        depth[env, j, i] = t
        color[env, j, i] = rgba


@wp.func
def bound_radius(kind: int, size: wp.vec3) -> float:
    if kind == PRIM_BOX:
        return wp.length(size)
    return size[0]


@wp.kernel
def rasterize_primitives(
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
    env_mask: wp.array[wp.int32],
    near_clip: float,
    roi_full: int,
    # outputs
    roi: wp.array[wp.vec4i],
    color: wp.array3d[wp.uint32],
    depth: wp.array3d[wp.float32],
):
    """One thread per environment: ROI of the target-coloured primitives, then a z-buffered draw of
    every primitive over its own bounds within the ROI (depth 0 and colour 0 mean no surface)."""
    env = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    height = color.shape[1]
    width = color.shape[2]
    k = intrinsics[0]
    cam_inv = wp.transform_inverse(cam_xform_w[env])
    world_body0 = env * bodies_per_world
    box = wp.vec4i(width, height, -1, -1)
    valid = True
    for c in range(7):
        if not wp.isfinite(cam_inv[c]):
            valid = False
    if roi_full != 0:
        box = wp.vec4i(0, 0, width - 1, height - 1)
    elif valid:
        for p in range(prim_kind.shape[0]):
            if prim_candidate[p] != 0:
                X = wp.transform_multiply(cam_inv, prim_world_xform(body_q, world_body0, prim_body[p], prim_xform[p]))
                b = project_bounds(wp.transform_get_translation(X), bound_radius(prim_kind[p], prim_size[p]), k,
                                   width, height, near_clip)
                if b[2] >= b[0] and b[3] >= b[1]:
                    box = wp.vec4i(wp.min(box[0], b[0]), wp.min(box[1], b[1]), wp.max(box[2], b[2]), wp.max(box[3], b[3]))
    roi[env] = box
    if not valid:
        return
    for j in range(box[1], box[3] + 1):
        for i in range(box[0], box[2] + 1):
            color[env, j, i] = wp.uint32(0)
            depth[env, j, i] = 0.0
    inv_fx = 1.0 / k[0]
    inv_fy = 1.0 / k[1]
    for p in range(prim_kind.shape[0]):
        X = wp.transform_multiply(cam_inv, prim_world_xform(body_q, world_body0, prim_body[p], prim_xform[p]))
        c_c = wp.transform_get_translation(X)
        q_c = wp.transform_get_rotation(X)
        kind = prim_kind[p]
        size = prim_size[p]
        b = box
        if kind != PRIM_PLANE:
            pb = project_bounds(c_c, bound_radius(kind, size), k, width, height, near_clip)
            b = wp.vec4i(wp.max(box[0], pb[0]), wp.max(box[1], pb[1]), wp.min(box[2], pb[2]), wp.min(box[3], pb[3]))
        # ray d = (dx, dy, -1): a hit's t is its forward depth. Per primitive, in the camera frame:
        o_l = wp.quat_rotate_inv(q_c, -c_c)  # camera origin in the primitive frame
        ex = wp.quat_rotate_inv(q_c, wp.vec3(1.0, 0.0, 0.0))  # R^T columns: d_l = dx ex + dy ey - ez
        ey = wp.quat_rotate_inv(q_c, wp.vec3(0.0, 1.0, 0.0))
        ez = wp.quat_rotate_inv(q_c, wp.vec3(0.0, 0.0, 1.0))
        cc = wp.dot(c_c, c_c) - size[0] * size[0]  # sphere: |c|^2 - r^2
        infinite_plane = kind == PRIM_PLANE and size[0] <= 0.0 and size[1] <= 0.0
        n_c = wp.quat_rotate(q_c, wp.vec3(0.0, 0.0, 1.0))  # plane normal
        n_dot_c = wp.dot(n_c, c_c)
        rgba = prim_color[p]
        # one loop per primitive kind, so the innermost loop has no dispatch
        if kind == PRIM_SPHERE:
            for j in range(b[1], b[3] + 1):
                dy = -(float(j) + 0.5 - k[3]) * inv_fy
                for i in range(b[0], b[2] + 1):
                    dx = (float(i) + 0.5 - k[2]) * inv_fx
                    dd = dx * dx + dy * dy + 1.0
                    cd = c_c[0] * dx + c_c[1] * dy - c_c[2]
                    disc = cd * cd - dd * cc
                    if disc >= 0.0:
                        sq = wp.sqrt(disc)
                        t = (cd - sq) / dd
                        if t <= near_clip:
                            t = (cd + sq) / dd
                        if t > near_clip:
                            depth_test_write(color, depth, env, j, i, t, rgba)
        elif infinite_plane:
            for j in range(b[1], b[3] + 1):
                dy = -(float(j) + 0.5 - k[3]) * inv_fy
                for i in range(b[0], b[2] + 1):
                    dx = (float(i) + 0.5 - k[2]) * inv_fx
                    nd = n_c[0] * dx + n_c[1] * dy - n_c[2]
                    if wp.abs(nd) > 1.0e-12:
                        t = n_dot_c / nd
                        if t > near_clip:
                            depth_test_write(color, depth, env, j, i, t, rgba)
        else:
            for j in range(b[1], b[3] + 1):
                dy = -(float(j) + 0.5 - k[3]) * inv_fy
                for i in range(b[0], b[2] + 1):
                    dx = (float(i) + 0.5 - k[2]) * inv_fx
                    d_l = dx * ex + dy * ey - ez
                    t = NO_HIT
                    if kind == PRIM_BOX:
                        t = intersect_box(o_l, d_l, size, near_clip)
                    else:
                        t = intersect_plane(o_l, d_l, size, near_clip)
                    if t < NO_HIT:
                        depth_test_write(color, depth, env, j, i, t, rgba)


def launch_rasterize_primitives(
    cam_xform_w, intrinsics, body_q, bodies_per_world, prims, env_mask, near_clip, roi_full, roi, color, depth
):
    """Launcher of `rasterize_primitives` (one thread per environment)."""
    wp.launch(
        rasterize_primitives,
        dim=cam_xform_w.shape[0],
        inputs=[
            cam_xform_w,
            intrinsics,
            body_q,
            bodies_per_world,
            prims.kind,
            prims.body,
            prims.xform,
            prims.size,
            prims.color,
            prims.candidate,
            env_mask,
            float(near_clip),
            int(roi_full),
        ],
        outputs=[roi, color, depth],
        device=cam_xform_w.device,
    )
