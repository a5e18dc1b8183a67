"""The rasterised frame and its cue in one pass: the merged rule's mask moments (the default), and on a CPU the
other blob rules' first pass.

`rasterize_and_segment_rows` draws a thread's ROI rows as `rasterize_rows` does and, for each pixel whose nearest
primitive has the target's colour (`matches_target`, tested once per run of one primitive), adds the pixel to the
thread's (count, sum x, sum y, sum depth), then adds those to `moments[env]` as `accumulate_target_moments` does:
the same pixels in the same order, so the moments equal the two kernels' bit for bit (tested), without the second
pass over the image and its colour tests. The colour and depth buffers are written as before (the other blob
rules, the mask observation and the recordings read them).

`rasterize_and_select_blob` (one thread per environment, a CPU's layout) draws the ROI in raster order and runs the
blob kernel's first pass (`join_mask_pixel`, the union with the already drawn W, NW, N and NE neighbours) on each
pixel as it is drawn, then its second pass and choice (`number_and_choose`): the same unions in the same order as
`select_target_blob` on the finished frame, so its blobs and moments are the two kernels' bit for bit (tested).
It counts the mask's sets as it joins them; with none or one (most frames) the one component's moments are the
sums of all its pixels, taken as they are drawn, and the second pass is skipped (the labels, scratch, are then
left unnumbered). A GPU draws each row in its own thread and keeps the row kernels of `newton_servo.kernels.blob_rows`.
"""

from __future__ import annotations

import warp as wp

from newton_servo.kernels.components import (
    BLOB_RULES,
    choose_blob,
    depth_step,
    join_mask_pixel,
    number_and_choose,
)
from newton_servo.kernels.cues import matches_target
from newton_servo.kernels.rasterize import CamPrim, launch_project_primitives, nearest_primitive, rows_per_env


@wp.kernel
def rasterize_and_segment_rows(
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
    """Thread (env, r) draws the ROI rows r, r + R, ... and adds their target-coloured pixels' moments to
    `moments[env]` (zeroed beforehand). R = H on a GPU, 1 on a CPU."""
    env, r = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    box = roi[env]
    k = intrinsics[env]
    inv_fx = 1.0 / k[0]
    inv_fy = 1.0 / k[1]
    n_prims = prim_kind.shape[0]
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


def launch_rasterize_and_segment(
    cam_xform_w, intrinsics, body_q, bodies_per_world, prims, target_scale, target_color, env_mask, near_clip,
    roi_full, roi, prim_cam, prim_bounds, color, depth, target_hue_deg, pcfg, moments
):
    """Launcher of `project_primitives` then `rasterize_and_segment_rows` (`moments` zeroed first); `pcfg` is a
    `PerceptionConfig`."""
    n, height, width = color.shape
    dev = color.device
    launch_project_primitives(cam_xform_w, intrinsics, body_q, bodies_per_world, prims, target_scale, target_color,
                              env_mask, near_clip, roi_full, roi, prim_cam, prim_bounds, height, width)
    moments.zero_()
    wp.launch(
        rasterize_and_segment_rows, dim=(n, rows_per_env(dev, height)),
        inputs=[intrinsics, prims.kind, prim_cam, prim_bounds, roi, env_mask, float(near_clip),
                rows_per_env(dev, height), float(target_hue_deg), float(pcfg.hue_tolerance_deg),
                float(pcfg.min_chroma)],
        outputs=[color, depth, moments], device=dev,
    )


@wp.kernel
def rasterize_and_select_blob(
    intrinsics: wp.array[wp.vec4],
    prim_kind: wp.array[wp.int32],
    prim_cam: wp.array2d[CamPrim],
    prim_bounds: wp.array2d[wp.vec4i],
    roi: wp.array[wp.vec4i],
    env_mask: wp.array[wp.int32],
    near_clip: float,
    target_hue_deg: float,
    hue_tol_deg: float,
    min_chroma: float,
    depth_step_m: float,
    rule: int,
    fresh: int,
    min_visible_px: int,
    merge_ratio: float,
    merge_hold_frames: int,
    depth_gate: float,
    cam_xform_w: wp.array[wp.transform],
    body_q: wp.array[wp.transform],
    bodies_per_world: int,
    target_body: int,
    # scratch and the tracker's state (`select_target_blob`'s)
    labels: wp.array2d[wp.int32],
    blobs: wp.array2d[wp.vec4],
    track: wp.array[wp.vec4],
    track_held: wp.array[wp.int32],
    # outputs
    color: wp.array3d[wp.uint32],
    depth: wp.array3d[wp.float32],
    moments: wp.array[wp.vec4],
    blob_count: wp.array[wp.int32],
):
    """One thread per environment: its ROI drawn row by row, each target-coloured pixel joined to its drawn
    neighbours as it is drawn, then the components numbered and the rule's one chosen (module doc)."""
    env = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    width = color.shape[2]
    box = roi[env]
    k = intrinsics[env]
    inv_fx = 1.0 / k[0]
    inv_fy = 1.0 / k[1]
    n_prims = prim_kind.shape[0]
    prev_p = int(-1)
    prev_match = bool(False)
    sets = int(0)  # the mask's sets so far: one per pixel, one less per merge
    acc = wp.vec4(0.0, 0.0, 0.0, 0.0)  # the moments of all mask pixels (the one component's, where there is one)
    for j in range(box[1], box[3] + 1):
        dy = -(float(j) + 0.5 - k[3]) * inv_fy
        up = j > box[1]
        m_nw = bool(False)
        z_nw = float(0.0)
        m_n = bool(False)
        z_n = float(0.0)
        if up and box[0] <= box[2]:
            m_n = labels[env, (j - 1) * width + box[0]] >= 0
            z_n = depth[env, j - 1, box[0]]
        m_w = bool(False)
        z_w = float(0.0)
        for i in range(box[0], box[2] + 1):
            dx = (float(i) + 0.5 - k[2]) * inv_fx
            p = j * width + i
            m_ne = bool(False)
            z_ne = float(0.0)
            if up and i < box[2]:
                m_ne = labels[env, p - width + 1] >= 0
                z_ne = depth[env, j - 1, i + 1]
            best_t, best_p = nearest_primitive(prim_cam, prim_bounds, env, n_prims, i, j, dx, dy, near_clip)
            match = bool(False)
            if best_p >= 0:
                c = prim_cam[env, best_p].color
                color[env, j, i] = c
                depth[env, j, i] = best_t
                if best_p != prev_p:
                    prev_p = best_p
                    prev_match = matches_target(c, target_hue_deg, hue_tol_deg, min_chroma)
                match = prev_match
            else:
                color[env, j, i] = wp.uint32(0)
                depth[env, j, i] = 0.0
            if not match:
                labels[env, p] = -1
                m_w = False
            else:
                sets += 1 - join_mask_pixel(labels, env, p, width, best_t, m_w, z_w, m_nw, z_nw, m_n, z_n, m_ne, z_ne,
                                            depth_step_m)
                acc = acc + wp.vec4(1.0, float(i) + 0.5, float(j) + 0.5, best_t)
                m_w = True
                z_w = best_t
            m_nw = m_n
            z_nw = z_n
            m_n = m_ne
            z_n = z_ne
    if sets <= 1:  # none or one component (the common case): its moments are the sums above, in the same order
        if sets == 1:
            blobs[env, 0] = acc
        choose_blob(env, sets, 0, rule, fresh, min_visible_px, merge_ratio, merge_hold_frames, depth_gate, intrinsics,
                    cam_xform_w, body_q, bodies_per_world, target_body, blobs, track, track_held, moments, blob_count)
    else:
        number_and_choose(env, box, width, depth, rule, fresh, min_visible_px, merge_ratio, merge_hold_frames,
                          depth_gate, intrinsics, cam_xform_w, body_q, bodies_per_world, target_body, labels, blobs,
                          track, track_held, moments, blob_count)


def launch_rasterize_and_select_blob(
    cam_xform_w, intrinsics, body_q, bodies_per_world, prims, target_scale, target_color, env_mask, near_clip,
    roi_full, roi, prim_cam, prim_bounds, color, depth, target_hue_deg, pcfg, fresh: bool, target_body: int, labels,
    blobs, track, track_held, moments, blob_count
):
    """Launcher of `project_primitives` then `rasterize_and_select_blob`; `pcfg` is a `PerceptionConfig` (its `blob`
    rule, not `merged`)."""
    n, height, width = color.shape
    launch_project_primitives(cam_xform_w, intrinsics, body_q, bodies_per_world, prims, target_scale, target_color,
                              env_mask, near_clip, roi_full, roi, prim_cam, prim_bounds, height, width)
    wp.launch(
        rasterize_and_select_blob, dim=n,
        inputs=[intrinsics, prims.kind, prim_cam, prim_bounds, roi, env_mask, float(near_clip), float(target_hue_deg),
                float(pcfg.hue_tolerance_deg), float(pcfg.min_chroma), depth_step(pcfg), BLOB_RULES[pcfg.blob],
                int(fresh), int(pcfg.min_visible_px), float(pcfg.merge_ratio), int(pcfg.merge_hold_frames),
                float(pcfg.depth_gate), cam_xform_w, body_q, int(bodies_per_world), int(target_body), labels, blobs,
                track, track_held],
        outputs=[color, depth, moments, blob_count], device=color.device,
    )
