"""The mask's components by rows (issue 27 on a GPU): `select_target_blob`'s labels, numbering, moments and selection
in kernels of one thread per image row of each environment (at large counts fewer, each taking every R-th row, by the
rasteriser's rule), for a GPU, where one thread per environment walking its ROI serially leaves the device idle
(4,096 environments are 128 warps).

The same union-find as `newton_servo.kernels.components` (roots are each set's smallest pixel index, so a component's
root is its first pixel in raster order), built in parallel:

1. `label_row_runs`: each row's runs (neighbouring mask pixels whose depths differ by at most the step) point to
   their first pixel; the rest of the ROI is -1.
2. `join_row_above`: each mask pixel joins its NW, N and NE neighbours that are near in depth, with Playne and
   Hawick's lock-free union (atomic min on the larger root; retried where another thread linked it first), except
   where a chain of joins made elsewhere already links the two: a neighbour its W neighbour in the same run joined
   (being near W's depth too), N where p joins NW and N is in NW's run, NE where p is linked to N and NE is in N's
   run. Inside a region only the ends of its runs join, one or two unions a run instead of one a pixel.
3. `count_row_roots`, `number_components`, `code_roots`: the roots of each row counted, numbered in raster order
   over the rows (a prefix sum per environment), and each root's label set to its component's code, -(k + 2) (k at
   most `MAX_BLOBS`: components past the kept ones share one code and are left out).
4. `sum_component_moments`: each mask pixel adds (1, x, y, depth) to its component's moments (atomically).
5. `choose_target_blob`: the selection rule (`choose_blob`) per environment.

The labels and numbering equal the serial kernel's; on a CPU (one thread per environment, its rows in order) the
moments are summed in raster order, as there, so the two paths agree bit for bit (tests/kernels/test_components.py).
On a GPU the moments' additions come in no fixed order, as the merged rule's do.
"""

from __future__ import annotations

import warp as wp

from newton_servo.kernels.components import (
    BLOB_RULES,
    MAX_BLOBS,
    choose_blob,
    depth_step,
    find_root,
    launch_select_target_blob,
)
from newton_servo.kernels.cues import matches_target, raster_threads


@wp.func
def unite(labels: wp.array2d[wp.int32], env: int, a: int, b: int):
    """Lock-free union of the sets of pixels a and b: the larger root links to the smaller by an atomic min; where
    another thread linked it first, go on from the root it now has."""
    ra = int(a)
    rb = int(b)
    done = bool(False)
    while not done:
        ra = find_root(labels, env, ra)
        rb = find_root(labels, env, rb)
        if ra < rb:
            old = wp.atomic_min(labels, env, rb, ra)
            done = old == rb
            rb = old
        elif rb < ra:
            old = wp.atomic_min(labels, env, ra, rb)
            done = old == ra
            ra = old
        else:
            done = True


@wp.kernel
def label_row_runs(
    color: wp.array3d[wp.uint32],
    depth: wp.array3d[wp.float32],
    roi: wp.array[wp.vec4i],
    env_mask: wp.array[wp.int32],
    target_hue_deg: float,
    hue_tol_deg: float,
    min_chroma: float,
    depth_step_m: float,
    rows_per_thread: int,
    labels: wp.array2d[wp.int32],
    blobs: wp.array2d[wp.vec4],
):
    """Thread (env, r): rows r, r + R, ... of the ROI; each mask pixel points to its run's first pixel, others -1."""
    env, r = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    if r == 0:
        for k in range(MAX_BLOBS):
            blobs[env, k] = wp.vec4(0.0, 0.0, 0.0, 0.0)
    width = color.shape[2]
    box = roi[env]
    for j in range(box[1] + r, box[3] + 1, rows_per_thread):
        last = wp.uint32(0)
        last_match = bool(False)
        start = int(-1)
        z_before = float(0.0)
        for i in range(box[0], box[2] + 1):
            p = j * width + i
            c = color[env, j, i]
            if c != last:
                last = c
                last_match = matches_target(c, target_hue_deg, hue_tol_deg, min_chroma)
            if not last_match:
                labels[env, p] = -1
                start = -1
                continue
            z = depth[env, j, i]
            if start < 0 or wp.abs(z - z_before) > depth_step_m:
                start = p
            labels[env, p] = start
            z_before = z


@wp.func
def near_above(labels: wp.array2d[wp.int32], depth: wp.array3d[wp.float32], env: int, q: int, j: int, i: int,
               z: float, depth_step_m: float) -> bool:
    """Whether pixel q (row j, column i) is in the mask and within `depth_step_m` of depth z."""
    return labels[env, q] >= 0 and wp.abs(depth[env, j, i] - z) <= depth_step_m


@wp.kernel
def join_row_above(
    depth: wp.array3d[wp.float32],
    roi: wp.array[wp.vec4i],
    env_mask: wp.array[wp.int32],
    depth_step_m: float,
    rows_per_thread: int,
    labels: wp.array2d[wp.int32],
):
    """Thread (env, r): each mask pixel of its rows (below the ROI's first) joins its near NW, N and NE neighbours."""
    env, r = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    width = depth.shape[2]
    box = roi[env]
    for j in range(box[1] + 1 + r, box[3] + 1, rows_per_thread):
        for i in range(box[0], box[2] + 1):
            p = j * width + i
            if labels[env, p] < 0:  # a pixel's mask membership never changes here (unions relink roots only)
                continue
            z = depth[env, j, i]
            # A join is left out where a chain already links p to that neighbour (module doc): W in p's run joined
            # its own N and NE (p's NW and N) where near W's depth; an upper neighbour in the run of one p is linked
            # to (NW for N, N for NE) is linked through that run.
            w_run = bool(False)
            z_w = float(0.0)
            nw = bool(False)
            if i > box[0]:
                w_run = near_above(labels, depth, env, p - 1, j, i - 1, z, depth_step_m)
                z_w = depth[env, j, i - 1]
                nw = near_above(labels, depth, env, p - width - 1, j - 1, i - 1, z, depth_step_m)
                if nw and not (w_run and wp.abs(depth[env, j - 1, i - 1] - z_w) <= depth_step_m):
                    unite(labels, env, p, p - width - 1)
            z_n = depth[env, j - 1, i]
            n = near_above(labels, depth, env, p - width, j - 1, i, z, depth_step_m)
            if n:
                by_w = w_run and wp.abs(z_n - z_w) <= depth_step_m
                by_nw = nw and wp.abs(z_n - depth[env, j - 1, i - 1]) <= depth_step_m
                if not (by_w or by_nw):
                    unite(labels, env, p, p - width)
            if i < box[2]:
                if near_above(labels, depth, env, p - width + 1, j - 1, i + 1, z, depth_step_m):
                    if not (n and wp.abs(depth[env, j - 1, i + 1] - z_n) <= depth_step_m):
                        unite(labels, env, p, p - width + 1)


@wp.kernel
def count_row_roots(
    roi: wp.array[wp.vec4i],
    env_mask: wp.array[wp.int32],
    width: int,
    rows_per_thread: int,
    labels: wp.array2d[wp.int32],
    rows: wp.array2d[wp.int32],
):
    """Thread (env, r): the roots (components' first pixels) in each of its rows, into `rows[env, j]`."""
    env, r = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    box = roi[env]
    for j in range(box[1] + r, box[3] + 1, rows_per_thread):
        n = int(0)
        for i in range(box[0], box[2] + 1):
            p = j * width + i
            if labels[env, p] == p:
                n += 1
        rows[env, j] = n


@wp.kernel
def number_components(roi: wp.array[wp.vec4i], env_mask: wp.array[wp.int32], rows: wp.array2d[wp.int32]):
    """Thread env: each ROI row's count of roots becomes the number of the components before it (raster order); the
    image's total into the last column."""
    env = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    box = roi[env]
    before = int(0)
    for j in range(box[1], box[3] + 1):
        n = rows[env, j]
        rows[env, j] = before
        before += n
    rows[env, rows.shape[1] - 1] = before


@wp.kernel
def code_roots(
    roi: wp.array[wp.vec4i],
    env_mask: wp.array[wp.int32],
    width: int,
    rows_per_thread: int,
    rows: wp.array2d[wp.int32],
    labels: wp.array2d[wp.int32],
):
    """Thread (env, r): each root of its rows gets its component's code -(k + 2), k its number (at most MAX_BLOBS)."""
    env, r = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    box = roi[env]
    for j in range(box[1] + r, box[3] + 1, rows_per_thread):
        k = rows[env, j]
        for i in range(box[0], box[2] + 1):
            p = j * width + i
            if labels[env, p] == p:
                labels[env, p] = -(wp.min(k, MAX_BLOBS) + 2)
                k += 1


@wp.kernel
def sum_component_moments(
    depth: wp.array3d[wp.float32],
    roi: wp.array[wp.vec4i],
    env_mask: wp.array[wp.int32],
    rows_per_thread: int,
    labels: wp.array2d[wp.int32],
    blobs: wp.array2d[wp.vec4],
):
    """Thread (env, r): each mask pixel of its rows adds (1, x, y, depth) to its kept component's moments."""
    env, r = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    width = depth.shape[2]
    box = roi[env]
    for j in range(box[1] + r, box[3] + 1, rows_per_thread):
        for i in range(box[0], box[2] + 1):
            p = j * width + i
            if labels[env, p] == -1:
                continue
            k = -labels[env, find_root(labels, env, p)] - 2
            if k < MAX_BLOBS:
                wp.atomic_add(blobs, env, k, wp.vec4(1.0, float(i) + 0.5, float(j) + 0.5, depth[env, j, i]))


@wp.kernel
def choose_target_blob(
    env_mask: wp.array[wp.int32],
    rows: wp.array2d[wp.int32],
    rule: int,
    fresh: int,
    min_visible_px: int,
    merge_ratio: float,
    merge_hold_frames: int,
    depth_gate: float,
    intrinsics: wp.array[wp.vec4],
    cam_xform_w: wp.array[wp.transform],
    body_q: wp.array[wp.transform],
    bodies_per_world: int,
    target_body: int,
    blobs: wp.array2d[wp.vec4],
    track: wp.array[wp.vec4],
    track_held: wp.array[wp.int32],
    moments: wp.array[wp.vec4],
    blob_count: wp.array[wp.int32],
):
    """Thread env: the selection rule over the numbered components (`choose_blob`)."""
    env = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    total = rows[env, rows.shape[1] - 1]
    count = wp.min(total, MAX_BLOBS)
    choose_blob(env, count, total - count, rule, fresh, min_visible_px, merge_ratio, merge_hold_frames, depth_gate,
                intrinsics, cam_xform_w, body_q, bodies_per_world, target_body, blobs, track, track_held, moments,
                blob_count)


def launch_select_target_blob_by_rows(color, depth, roi, env_mask, intrinsics, target_hue_deg, pcfg, fresh: bool,
                                      cam_xform_w, body_q, bodies_per_world: int, target_body: int, labels, blobs,
                                      rows, track, track_held, moments, blob_count, threads: int | None = None) -> None:
    """Launcher of the row kernels, in order (module doc); `rows` is (N, H + 1) int32 scratch, the rest as
    `launch_select_target_blob`'s; `threads` per environment, each taking every `threads`-th row, else the
    rasteriser's rule on a GPU (`raster_threads`: at 262,144 environments on one H200 8 threads an environment ran
    `nearest` at 45.6 M env-steps/s against 41.7-41.8 M with one a row, 46.3 M with 16; at 4,096 one a row was best,
    8.1-8.2 M against 7.1 M with 16) and one an environment on a CPU."""
    n, height, width = color.shape
    dev = color.device
    if threads:
        per = min(height, int(threads))
    else:
        per = raster_threads(height, n) if wp.get_device(dev).is_cuda else 1
    step = depth_step(pcfg)
    wp.launch(label_row_runs, dim=(n, per),
              inputs=[color, depth, roi, env_mask, float(target_hue_deg), float(pcfg.hue_tolerance_deg),
                      float(pcfg.min_chroma), step, per], outputs=[labels, blobs], device=dev)
    wp.launch(join_row_above, dim=(n, per), inputs=[depth, roi, env_mask, step, per], outputs=[labels], device=dev)
    wp.launch(count_row_roots, dim=(n, per), inputs=[roi, env_mask, width, per, labels], outputs=[rows], device=dev)
    wp.launch(number_components, dim=n, inputs=[roi, env_mask], outputs=[rows], device=dev)
    wp.launch(code_roots, dim=(n, per), inputs=[roi, env_mask, width, per, rows], outputs=[labels], device=dev)
    wp.launch(sum_component_moments, dim=(n, per), inputs=[depth, roi, env_mask, per, labels], outputs=[blobs],
              device=dev)
    wp.launch(choose_target_blob, dim=n,
              inputs=[env_mask, rows, BLOB_RULES[pcfg.blob], int(fresh), int(pcfg.min_visible_px),
                      float(pcfg.merge_ratio), int(pcfg.merge_hold_frames), float(pcfg.depth_gate), intrinsics,
                      cam_xform_w, body_q, int(bodies_per_world), int(target_body), blobs, track, track_held],
              outputs=[moments, blob_count], device=dev)


def launch_select_blob(color, depth, roi, env_mask, intrinsics, target_hue_deg, pcfg, fresh: bool, cam_xform_w,
                       body_q, bodies_per_world: int, target_body: int, labels, blobs, rows, track, track_held,
                       moments, blob_count, by_rows: bool | None = None, threads: int | None = None) -> None:
    """The blob rule's cue moments: by rows (`launch_select_target_blob_by_rows`, `threads` per environment) on a
    GPU, one thread per environment (`launch_select_target_blob`) on a CPU; `by_rows` picks either anywhere."""
    if by_rows is None:
        by_rows = wp.get_device(color.device).is_cuda
    common = (color, depth, roi, env_mask, intrinsics, target_hue_deg, pcfg, fresh, cam_xform_w, body_q,
              bodies_per_world, target_body, labels, blobs)
    if by_rows:
        launch_select_target_blob_by_rows(*common, rows, track, track_held, moments, blob_count, threads)
    else:
        launch_select_target_blob(*common, track, track_held, moments, blob_count)
