"""The mask's components by bands of rows (issue 27 on a GPU): `select_target_blob`'s labels, numbering, moments and
selection in kernels of several threads per environment, for a GPU, where one thread per environment walking its ROI
serially leaves the device idle (4,096 environments are 128 warps).

The same union-find as `newton_servo.kernels.components` (roots are each set's smallest pixel index, so a component's
root is its first pixel in raster order), built in parallel over B bands of the ROI's rows (B threads an
environment, band b the b-th of B near-equal runs of consecutive ROI rows):

1. `label_bands`: each band's own pass 1 (`label_mask_rows`, the per-environment kernel's, the band's first row
   joining nothing above it), drawing each pixel first where the primitives are given (the frame is then never read
   back); the band's sets (kept per band) and its mask pixels' moments (summed in raster order) added to the image's.
2. `join_band_tops` (`newton_servo.kernels.band_joins`, one thread a band): the bands' first rows join the row
   above (the band before's last) with a lock-free union; where the bands on both sides are one set each (a target's
   blob, most frames) one near pair joins them. Each union that links two sets comes off the image's sets, which are
   then its components. With none or one (most frames) the image's moments are the component's, and the numbering
   below returns at once.
3. `count_row_roots`, `code_roots`: the roots of each row counted, then each root's label set to its component's
   code, -(k + 2), k its number in raster order (the rows above's counts, then the row's roots before it; at most
   `MAX_BLOBS`: components past the kept ones share one code and are left out).
4. `sum_component_moments`: each mask pixel adds (1, x, y, depth) to its component's moments (atomically).
5. `choose_target_blob`: the selection rule (`choose_blob`) per environment.

With one band (a CPU's default) the labels, sets and moments are the per-environment kernel's, bit for bit (the same
function, the same additions in the same order; tests/kernels/test_components.py); with more, the components are the
same (against scipy) and the moments sums of the same pixels in another order. On a GPU the numbered components'
moments are added in no fixed order, as the merged rule's are.
"""

from __future__ import annotations

import warp as wp

from newton_servo.kernels.band_joins import band_rows, join_band_tops
from newton_servo.kernels.components import (
    BLOB_RULES,
    MAX_BLOBS,
    choose_blob,
    depth_step,
    find_root,
    label_mask_rows,
    launch_select_target_blob,
)
from newton_servo.kernels.cues import raster_threads
from newton_servo.kernels.rasterize import CamPrim


class RowScratch:
    """The band kernels' scratch for n environments of `height` rows."""

    def __init__(self, n: int, height: int, device=None):
        self.rows = wp.zeros((n, height), dtype=wp.int32, device=device)
        """(N, H) the bands' own sets (band b's at b, `label_bands`), then each ROI row's count of roots
        (`count_row_roots`, after the joins have read the bands')."""
        self.sets = wp.zeros(n, dtype=wp.int32, device=device)
        """(N,) the image's components: the bands' sets, less the links that joined them (zero between frames)."""
        self.acc = wp.zeros(n, dtype=wp.vec4, device=device)
        """(N,) the moments of all the image's mask pixels, the bands' sums added up (zero between frames)."""


@wp.kernel
def label_bands(
    color: wp.array3d[wp.uint32],
    depth: wp.array3d[wp.float32],
    roi: wp.array[wp.vec4i],
    env_mask: wp.array[wp.int32],
    intrinsics: wp.array[wp.vec4],
    target_hue_deg: float,
    hue_tol_deg: float,
    min_chroma: float,
    depth_step_m: float,
    bands: int,
    # the primitives to draw as each pixel is reached (empty: `color` and `depth` hold the finished frame)
    prim_cam: wp.array2d[CamPrim],
    prim_bounds: wp.array2d[wp.vec4i],
    near_clip: float,
    labels: wp.array2d[wp.int32],
    blobs: wp.array2d[wp.vec4],
    band_sets: wp.array2d[wp.int32],
    sets: wp.array[wp.int32],
    acc: wp.array[wp.vec4],
):
    """Thread (env, b): band b's pass 1 (`label_mask_rows`; drawn as it goes with `prim_cam`); its sets into
    `band_sets[env, b]`, and its sets and moments added to the image's (`sets`, `acc`, zeroed before)."""
    env, b = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    if b == 0:
        for k in range(MAX_BLOBS):
            blobs[env, k] = wp.vec4(0.0, 0.0, 0.0, 0.0)
    box = roi[env]
    j_first, j_last = band_rows(box, b, bands)
    if j_first > j_last:  # an empty band: so is every band after it, whose joins return before reading its sets
        return
    own, band_acc = label_mask_rows(env, box, j_first, j_last, color, depth, labels, prim_cam, prim_bounds, near_clip,
                                    intrinsics[env], target_hue_deg, hue_tol_deg, min_chroma, depth_step_m)
    band_sets[env, b] = own
    if own > 0:
        wp.atomic_add(sets, env, own)
        wp.atomic_add(acc, env, band_acc)


@wp.func
def numbered(env_mask: wp.array[wp.int32], sets: wp.array[wp.int32], env: int) -> bool:
    """Whether environment env's components are numbered: in the mask, with two or more."""
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return False
    return sets[env] > 1


@wp.kernel
def count_row_roots(
    roi: wp.array[wp.vec4i],
    env_mask: wp.array[wp.int32],
    width: int,
    rows_per_thread: int,
    sets: wp.array[wp.int32],
    labels: wp.array2d[wp.int32],
    rows: wp.array2d[wp.int32],
):
    """Thread (env, r): the roots (components' first pixels) in each of its rows, into `rows[env, j]`."""
    env, r = wp.tid()
    if not numbered(env_mask, sets, env):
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
def code_roots(
    roi: wp.array[wp.vec4i],
    env_mask: wp.array[wp.int32],
    width: int,
    rows_per_thread: int,
    sets: wp.array[wp.int32],
    rows: wp.array2d[wp.int32],
    labels: wp.array2d[wp.int32],
):
    """Thread (env, r): each root of its rows gets its component's code -(k + 2), k its number in raster order (the
    roots of the ROI rows above, then those before it in its row; at most MAX_BLOBS)."""
    env, r = wp.tid()
    if not numbered(env_mask, sets, env):
        return
    box = roi[env]
    k = int(0)
    j_done = box[1]  # the rows counted into k
    for j in range(box[1] + r, box[3] + 1, rows_per_thread):
        for jj in range(j_done, j):
            k += rows[env, jj]
        for i in range(box[0], box[2] + 1):
            p = j * width + i
            if labels[env, p] == p:
                labels[env, p] = -(wp.min(k, MAX_BLOBS) + 2)
                k += 1
        j_done = j + 1


@wp.kernel
def sum_component_moments(
    depth: wp.array3d[wp.float32],
    roi: wp.array[wp.vec4i],
    env_mask: wp.array[wp.int32],
    rows_per_thread: int,
    sets: wp.array[wp.int32],
    labels: wp.array2d[wp.int32],
    blobs: wp.array2d[wp.vec4],
):
    """Thread (env, r): each mask pixel of its rows adds (1, x, y, depth) to its kept component's moments (a pixel
    whose label equals the last one's is of its component: one search a run of them)."""
    env, r = wp.tid()
    if not numbered(env_mask, sets, env):
        return
    width = depth.shape[2]
    box = roi[env]
    for j in range(box[1] + r, box[3] + 1, rows_per_thread):
        raw_before = int(-1)
        k = int(0)
        for i in range(box[0], box[2] + 1):
            p = j * width + i
            raw = labels[env, p]
            if raw == -1:
                continue
            if raw != raw_before:
                raw_before = raw
                k = -labels[env, find_root(labels, env, p)] - 2
            if k < MAX_BLOBS:
                wp.atomic_add(blobs, env, k, wp.vec4(1.0, float(i) + 0.5, float(j) + 0.5, depth[env, j, i]))


@wp.kernel
def choose_target_blob(
    env_mask: wp.array[wp.int32],
    sets: wp.array[wp.int32],
    acc: wp.array[wp.vec4],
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
    """Thread env: the selection rule over the numbered components (`choose_blob`); with one, the image's moments."""
    env = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    total = sets[env]
    if total == 1:
        blobs[env, 0] = acc[env]
    sets[env] = 0  # zero for the next frame's bands (no memset a frame)
    acc[env] = wp.vec4(0.0, 0.0, 0.0, 0.0)
    count = wp.min(total, MAX_BLOBS)
    choose_blob(env, count, total - count, rule, fresh, min_visible_px, merge_ratio, merge_hold_frames, depth_gate,
                intrinsics, cam_xform_w, body_q, bodies_per_world, target_body, blobs, track, track_held, moments,
                blob_count)


MIN_BANDS = 16
"""On a GPU, the fewest bands an environment of the default rule (`blob_bands`): one H100, 2026-12-24, nearest at
262,144 environments with 8, 16 and 48 bands: 70 %, 73 % and 57 % of merged's env-steps/s (the joins' short cut made
more bands cheap; `results/gpu_h100_2026-12-24_joins/`)."""


def gpu_bands(height: int, num_envs: int) -> int:
    """The default bands an environment on a GPU: the rasteriser's threads an environment (`raster_threads`: one a row
    at 4,096 environments of 48 rows) but at least `MIN_BANDS` (and at most one a row)."""
    return min(height, max(MIN_BANDS, raster_threads(height, num_envs)))


def blob_bands(height: int, num_envs: int, device, threads: int | None = None) -> int:
    """Bands (threads) an environment of the band kernels: `threads` (at most one a row), else `gpu_bands` on a GPU
    and one on a CPU."""
    if threads:
        return min(height, int(threads))
    return gpu_bands(height, num_envs) if wp.get_device(device).is_cuda else 1


def launch_select_target_blob_by_rows(color, depth, roi, env_mask, intrinsics, target_hue_deg, pcfg, fresh: bool,
                                      cam_xform_w, body_q, bodies_per_world: int, target_body: int, labels, blobs,
                                      scratch: RowScratch, track, track_held, moments, blob_count,
                                      threads: int | None = None, prim_cam=None, prim_bounds=None,
                                      near_clip: float = 0.0) -> None:
    """Launcher of the band kernels, in order (module doc); the rest as `launch_select_target_blob`'s (with
    `prim_cam` and `prim_bounds` the frame is drawn as the bands are labelled); `threads`: bands an environment
    (`blob_bands`)."""
    n, height, width = color.shape
    dev = color.device
    per = blob_bands(height, n, dev, threads)
    step = depth_step(pcfg)
    sets, acc = scratch.sets, scratch.acc  # zero here (`choose_target_blob` leaves them so)
    wp.launch(label_bands, dim=(n, per),
              inputs=[color, depth, roi, env_mask, intrinsics, float(target_hue_deg), float(pcfg.hue_tolerance_deg),
                      float(pcfg.min_chroma), step, per, prim_cam, prim_bounds, float(near_clip)],
              outputs=[labels, blobs, scratch.rows, sets, acc], device=dev)
    if per > 1:
        wp.launch(join_band_tops, dim=(n, per), inputs=[depth, roi, env_mask, step, per, scratch.rows, labels],
                  outputs=[sets], device=dev)
    wp.launch(count_row_roots, dim=(n, per), inputs=[roi, env_mask, width, per, sets, labels],
              outputs=[scratch.rows], device=dev)
    wp.launch(code_roots, dim=(n, per), inputs=[roi, env_mask, width, per, sets, scratch.rows], outputs=[labels],
              device=dev)
    wp.launch(sum_component_moments, dim=(n, per), inputs=[depth, roi, env_mask, per, sets, labels],
              outputs=[blobs], device=dev)
    wp.launch(choose_target_blob, dim=n,
              inputs=[env_mask, sets, acc, BLOB_RULES[pcfg.blob], int(fresh), int(pcfg.min_visible_px),
                      float(pcfg.merge_ratio), int(pcfg.merge_hold_frames), float(pcfg.depth_gate), intrinsics,
                      cam_xform_w, body_q, int(bodies_per_world), int(target_body), blobs, track, track_held],
              outputs=[moments, blob_count], device=dev)


def launch_select_blob(color, depth, roi, env_mask, intrinsics, target_hue_deg, pcfg, fresh: bool, cam_xform_w,
                       body_q, bodies_per_world: int, target_body: int, labels, blobs, scratch: RowScratch, track,
                       track_held, moments, blob_count, by_rows: bool | None = None, threads: int | None = None,
                       prim_cam=None, prim_bounds=None, near_clip: float = 0.0) -> None:
    """The blob rule's cue moments: by bands (`launch_select_target_blob_by_rows`, `threads` an environment) on a
    GPU, one thread per environment (`launch_select_target_blob`) on a CPU; `by_rows` picks either anywhere. With
    `prim_cam` and `prim_bounds` (`project_primitives`'s) the frame is drawn as it is labelled."""
    if by_rows is None:
        by_rows = wp.get_device(color.device).is_cuda
    common = (color, depth, roi, env_mask, intrinsics, target_hue_deg, pcfg, fresh, cam_xform_w, body_q,
              bodies_per_world, target_body, labels, blobs)
    if by_rows:
        launch_select_target_blob_by_rows(*common, scratch, track, track_held, moments, blob_count, threads,
                                          prim_cam, prim_bounds, near_clip)
    else:
        launch_select_target_blob(*common, track, track_held, moments, blob_count, prim_cam, prim_bounds, near_clip)
