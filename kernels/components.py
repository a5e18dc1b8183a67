"""The blob a cue is taken from (issue 27): 8-connected components of the target-colour mask, per environment on the
device (both perception paths), and a selection rule.

`select_target_blob` (one thread per environment, over its ROI) labels the mask in two raster passes with a
union-find whose roots are each component's first pixel (links go to the smaller index), then numbers the
components in raster order of their first pixel and sums each one's moments (count, sum x, sum y, sum depth). Two
neighbouring mask pixels are joined only where their depths differ by at most `PerceptionConfig.blob_depth_step_m`,
so a same-colour object in front of another is a component of its own where they touch in the image. Up to
`MAX_BLOBS` components are kept per image; pixels of further ones are left out (counted in `blob_count`). The
selected component's moments become the cue (`finalize_cues`), so u, v, d are of one blob, not of every
target-coloured pixel:

- `largest`: the component with the most pixels (the first in raster order on a tie);
- `nearest`: a tracker. It keeps a reference per environment in `track` (pixel x, y, mean depth z, pixel count) and
  takes the component nearest it in the image and in depth (a metre of depth counts as f / z pixels), among those
  whose mean depth is within `depth_gate` z of it: where none is (a same-colour object hides the target), the cue
  says the target is not seen. An episode's first frame starts the reference on the target (the component nearest
  its ground-truth projection, as a tracking benchmark's first-frame box; none where the target is behind the
  camera). The chosen component becomes the reference, unless the image holds fewer components than the frame
  before and the chosen one more than `merge_ratio` times the pixels the reference would have at its depth (pixels
  go as 1 / z^2): the target merged with a same-colour neighbour at its depth, and their centroid is neither's. The
  reference is then kept and the cue says the target is not seen, while the component stays that large and no new
  one appears (at most `merge_hold_frames` frames); after the split the component nearest the reference is taken. A
  loss keeps the reference; with none, the rule is `largest`.

`merged` (every mask pixel, one centroid: SPEC 2's, the paper's study) does not come here.
"""

from __future__ import annotations

import warp as wp

from newton_servo.kernels.cues import matches_target, project_target_centre
from newton_servo.kernels.rasterize import CamPrim, nearest_primitive

MAX_BLOBS = 16
BLOB_RULES = {"merged": 0, "largest": 1, "nearest": 2}
"""`PerceptionConfig.blob` -> the rule code of `select_target_blob` (merged: SPEC 2's moments kernel, not this one)."""


@wp.func
def find_root(labels: wp.array2d[wp.int32], env: int, p: int) -> int:
    """The root of pixel p's set (a pixel whose label is itself), or the first pixel met that holds a component code
    (a negative label, after the second pass numbered it)."""
    q = p
    while labels[env, q] >= 0 and labels[env, q] != q:
        q = labels[env, q]
    return q


@wp.func
def largest_blob(blobs: wp.array2d[wp.vec4], env: int, count: int) -> int:
    """The component (of the first `count` >= 1) with the most pixels, the first on a tie."""
    best = int(0)
    for k in range(1, count):
        if blobs[env, k][0] > blobs[env, best][0]:
            best = k
    return best


@wp.func
def nearest_blob(blobs: wp.array2d[wp.vec4], env: int, count: int, ref: wp.vec4, depth_gate: float) -> int:
    """The component (of the first `count`) nearest `ref` (pixel x, y, depth z [m]): the squared pixel distance plus
    the depth difference's at f / z pixels a metre (f = `ref[3]`); -1 where every one's mean depth is more than
    `depth_gate` z away from z."""
    best = int(-1)
    best_d = float(1.0e30)
    px_per_m = ref[3] / ref[2]
    for k in range(count):
        b = blobs[env, k]
        dz = b[3] / b[0] - ref[2]
        if wp.abs(dz) > depth_gate * ref[2]:
            continue
        dx = b[1] / b[0] - ref[0]
        dy = b[2] / b[0] - ref[1]
        d2 = dx * dx + dy * dy + dz * dz * px_per_m * px_per_m
        if d2 < best_d:
            best_d = d2
            best = k
    return best


@wp.func
def choose_blob(
    env: int,
    count: int,
    extra: int,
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
    """The selection rule over an image's first `count` components (`extra` more were not kept): the chosen one's
    moments, the track's update and the image's component count (module doc)."""
    before = blob_count[env]  # the previous frame's
    blob_count[env] = count + extra
    if rule != 2:  # largest
        moments[env] = wp.vec4(0.0, 0.0, 0.0, 0.0)
        if count > 0:
            moments[env] = blobs[env, largest_blob(blobs, env, count)]
        return
    # nearest: the reference (x, y, z) and its pixel count (0: unknown); z 0: no reference
    k0 = intrinsics[env]
    ref = track[env]
    held = track_held[env]
    if fresh != 0:
        t = project_target_centre(cam_xform_w[env],
                                  wp.transform_get_translation(body_q[env * bodies_per_world + target_body]), k0)
        ref = wp.vec4(t[0], t[1], wp.max(t[2], 0.0), 0.0)  # the designated target (none behind the camera)
        held = 0
        track[env] = ref
        track_held[env] = 0
    moments[env] = wp.vec4(0.0, 0.0, 0.0, 0.0)
    if count == 0:
        return
    best = int(0)
    if ref[2] > 0.0:
        best = nearest_blob(blobs, env, count, wp.vec4(ref[0], ref[1], ref[2], k0[0]), depth_gate)
        if best < 0:  # nothing at the reference's depth: the target is not seen
            return
    else:
        best = largest_blob(blobs, env, count)
    b = blobs[env, best]
    if b[0] < float(min_visible_px):  # too small to be seen (the cue says so): the reference stays
        moments[env] = b
        return
    n = count + extra
    zb = b[3] / b[0]
    expected = ref[3] * (ref[2] / zb) * (ref[2] / zb)  # the reference's pixels at this depth
    if (ref[3] > 0.0 and b[0] > merge_ratio * expected and held < merge_hold_frames
            and (n < before or (held > 0 and n <= before))):  # two became one, and have not split since
        track_held[env] = held + 1  # merged with a neighbour: the reference stays, the target is not seen
        return
    moments[env] = b
    track[env] = wp.vec4(b[1] / b[0], b[2] / b[0], zb, b[0])
    track_held[env] = 0


@wp.func
def join_counted(labels: wp.array2d[wp.int32], env: int, root: int, q: int):
    """Union of the set whose root is `root` with pixel q's: the larger root links to the smaller (roots stay first
    pixels). Returns the union's root, and 1 where two sets became one (0 where q was already in root's)."""
    rq = find_root(labels, env, q)
    if rq < root:
        labels[env, root] = rq
        return rq, 1
    if root < rq:
        labels[env, rq] = root
        return root, 1
    return root, 0


@wp.func
def join_mask_pixel(labels: wp.array2d[wp.int32], env: int, p: int, width: int, z: float, m_w: bool, z_w: float,
                    root_w: int, m_nw: bool, z_nw: float, m_n: bool, z_n: float, m_ne: bool, z_ne: float,
                    depth_step_m: float):
    """Pass 1's step for mask pixel p (depth z): p joins the sets of its neighbours W, NW, N, NE (`m_*`: mask pixels,
    `z_*`: depths) within `depth_step_m` of z. Neighbouring mask pixels near in depth are one set once both are
    passed: a near W (its root `root_w`, the last step's) takes p in with no search and brings N and NW where they are
    near W; N brings NE where near it. Returns p's root and the set count's fall (-1: p is a new set)."""
    merges = int(-1)
    m = int(0)
    root = p
    w_near = m_w and wp.abs(z_w - z) <= depth_step_m
    if w_near:
        root = root_w  # a run goes on: p is in W's set
        merges = 0
    labels[env, p] = root
    n_near = m_n and wp.abs(z_n - z) <= depth_step_m
    if n_near and not (w_near and wp.abs(z_n - z_w) <= depth_step_m):
        root, m = join_counted(labels, env, root, p - width)
        merges += m
    if m_nw and wp.abs(z_nw - z) <= depth_step_m:
        if not ((n_near and wp.abs(z_nw - z_n) <= depth_step_m)
                or (w_near and wp.abs(z_nw - z_w) <= depth_step_m)):
            root, m = join_counted(labels, env, root, p - width - 1)
            merges += m
    if m_ne and wp.abs(z_ne - z) <= depth_step_m:
        if not (n_near and wp.abs(z_ne - z_n) <= depth_step_m):
            root, m = join_counted(labels, env, root, p - width + 1)
            merges += m
    return root, merges


@wp.func
def number_and_choose(env: int, box: wp.vec4i, width: int, depth: wp.array3d[wp.float32], rule: int, fresh: int,
                      min_visible_px: int, merge_ratio: float, merge_hold_frames: int, depth_gate: float,
                      intrinsics: wp.array[wp.vec4], cam_xform_w: wp.array[wp.transform],
                      body_q: wp.array[wp.transform], bodies_per_world: int, target_body: int,
                      labels: wp.array2d[wp.int32], blobs: wp.array2d[wp.vec4], track: wp.array[wp.vec4],
                      track_held: wp.array[wp.int32], moments: wp.array[wp.vec4], blob_count: wp.array[wp.int32]):
    """Pass 2 over the ROI `box` after pass 1's sets (`labels`), then the rule's choice (`choose_blob`)."""
    # pass 2: number the components by their first pixel, sum each one's moments. A mask pixel whose label equals
    # the last one's (a run pointing at one pixel) is of the same component; the sums of the component being added
    # to are held in `acc` and written back when another comes: the same additions in the same order as adding
    # each pixel into `blobs` itself
    count = int(0)
    extra = int(0)
    raw_before = int(-1)
    k = int(-1)
    k_acc = int(-1)
    acc = wp.vec4(0.0, 0.0, 0.0, 0.0)
    for j in range(box[1], box[3] + 1):
        for i in range(box[0], box[2] + 1):
            p = j * width + i
            raw = labels[env, p]
            if raw == -1:
                continue
            if raw != raw_before:
                raw_before = raw
                q = find_root(labels, env, p)
                code = labels[env, q]
                if code == q:  # p is its component's first pixel: a new component
                    if count < MAX_BLOBS:
                        code = -(count + 2)
                        blobs[env, count] = wp.vec4(0.0, 0.0, 0.0, 0.0)
                        count += 1
                    else:
                        code = -(MAX_BLOBS + 2)
                        extra += 1
                k = -code - 2
            labels[env, p] = -(k + 2)
            if k != k_acc:
                if k_acc >= 0 and k_acc < MAX_BLOBS:
                    blobs[env, k_acc] = acc
                k_acc = k
                if k < MAX_BLOBS:
                    acc = blobs[env, k]
            if k < MAX_BLOBS:
                acc = acc + wp.vec4(1.0, float(i) + 0.5, float(j) + 0.5, depth[env, j, i])
    if k_acc >= 0 and k_acc < MAX_BLOBS:
        blobs[env, k_acc] = acc
    choose_blob(env, count, extra, rule, fresh, min_visible_px, merge_ratio, merge_hold_frames, depth_gate, intrinsics,
                cam_xform_w, body_q, bodies_per_world, target_body, blobs, track, track_held, moments, blob_count)


@wp.func
def label_mask_rows(env: int, box: wp.vec4i, j_first: int, j_last: int, color: wp.array3d[wp.uint32],
                    depth: wp.array3d[wp.float32], labels: wp.array2d[wp.int32], prim_cam: wp.array2d[CamPrim],
                    prim_bounds: wp.array2d[wp.vec4i], near_clip: float, k: wp.vec4, target_hue_deg: float,
                    hue_tol_deg: float, min_chroma: float, depth_step_m: float):
    """Pass 1 over the ROI `box`'s rows `j_first`..`j_last` (row `j_first` joins nothing above it): union-find over
    the mask, 8-connected: each mask pixel joins those of W, NW, N and NE (the neighbours before it in raster order;
    `join_mask_pixel`). Whether each neighbour is a mask pixel, and its depth, slide along the row in registers (the
    row above's NE becomes the next pixel's N, then NW), so each pixel reads the row above once. With `prim_cam` (not
    empty) each pixel is drawn (as `rasterize_rows` does) just before its step, so the pass sees what it would see on
    the finished frame. Returns the rows' sets (components among them alone) and all their mask pixels' moments
    (count, sum x, sum y, sum depth), summed in raster order."""
    width = color.shape[2]
    draw = prim_cam.shape[0] > 0
    n_prims = int(0)
    if draw:
        n_prims = prim_cam.shape[1]
    inv_fx = 1.0 / k[0]
    inv_fy = 1.0 / k[1]
    last = wp.uint32(0)
    last_match = bool(False)  # colour 0 (nothing drawn) never matches
    sets = int(0)
    acc = wp.vec4(0.0, 0.0, 0.0, 0.0)
    for j in range(j_first, j_last + 1):
        up = j > j_first
        m_nw = bool(False)
        z_nw = float(0.0)
        m_n = bool(False)
        z_n = float(0.0)
        if up and box[0] <= box[2]:
            m_n = labels[env, (j - 1) * width + box[0]] >= 0
            z_n = depth[env, j - 1, box[0]]
        m_w = bool(False)
        z_w = float(0.0)
        root_w = int(-1)  # W's root, while W is a mask pixel
        for i in range(box[0], box[2] + 1):
            p = j * width + i
            m_ne = bool(False)
            z_ne = float(0.0)
            if up and i < box[2]:
                m_ne = labels[env, p - width + 1] >= 0
                z_ne = depth[env, j - 1, i + 1]
            c = wp.uint32(0)
            z = float(0.0)
            if draw:
                dx = (float(i) + 0.5 - k[2]) * inv_fx
                dy = -(float(j) + 0.5 - k[3]) * inv_fy
                t, q = nearest_primitive(prim_cam, prim_bounds, env, n_prims, i, j, dx, dy, near_clip)
                if q >= 0:
                    c = prim_cam[env, q].color
                    z = t
                color[env, j, i] = c
                depth[env, j, i] = z
            else:
                c = color[env, j, i]
                z = depth[env, j, i]
            if c != last:  # neighbouring pixels mostly share a colour: test each new one once
                last = c
                last_match = matches_target(c, target_hue_deg, hue_tol_deg, min_chroma)
            if not last_match:
                labels[env, p] = -1
                m_w = False
            else:
                root_w, merges = join_mask_pixel(labels, env, p, width, z, m_w, z_w, root_w, m_nw, z_nw, m_n, z_n,
                                                 m_ne, z_ne, depth_step_m)
                sets -= merges
                acc = acc + wp.vec4(1.0, float(i) + 0.5, float(j) + 0.5, z)
                m_w = True
                z_w = z
            m_nw = m_n
            z_nw = z_n
            m_n = m_ne
            z_n = z_ne
    return sets, acc


@wp.kernel
def select_target_blob(
    color: wp.array3d[wp.uint32],
    depth: wp.array3d[wp.float32],
    roi: wp.array[wp.vec4i],
    env_mask: wp.array[wp.int32],
    intrinsics: wp.array[wp.vec4],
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
    # the primitives to draw as each pixel is reached (empty: `color` and `depth` hold the finished frame)
    prim_cam: wp.array2d[CamPrim],
    prim_bounds: wp.array2d[wp.vec4i],
    near_clip: float,
    # scratch
    labels: wp.array2d[wp.int32],
    blobs: wp.array2d[wp.vec4],
    # state (`nearest`): the reference (pixel x, y, mean depth [m] (0: none), pixel count (0: unknown)), frames
    # the target has not been seen while it was kept
    track: wp.array[wp.vec4],
    track_held: wp.array[wp.int32],
    # outputs
    moments: wp.array[wp.vec4],
    blob_count: wp.array[wp.int32],
):
    """One thread per environment: the mask's components in its ROI, and the selected one's moments (module doc).
    `fresh` 1: an episode's first frame (`nearest` starts its track on the target's ground-truth projection). With
    `prim_cam` it draws each pixel as pass 1 reaches it (`label_mask_rows`). The sets are counted as they are joined,
    and all mask pixels' moments summed in raster order: with none or one component (most frames) those sums are its
    moments and pass 2 is skipped (the labels, scratch, are then left unnumbered)."""
    env = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    width = color.shape[2]
    box = roi[env]
    sets, acc = label_mask_rows(env, box, box[1], box[3], color, depth, labels, prim_cam, prim_bounds, near_clip,
                                intrinsics[env], target_hue_deg, hue_tol_deg, min_chroma, depth_step_m)
    if sets <= 1:  # the one component's moments: the sums above, the additions pass 2 would make, in its order
        if sets == 1:
            blobs[env, 0] = acc
        choose_blob(env, sets, 0, rule, fresh, min_visible_px, merge_ratio, merge_hold_frames, depth_gate, intrinsics,
                    cam_xform_w, body_q, bodies_per_world, target_body, blobs, track, track_held, moments, blob_count)
    else:
        number_and_choose(env, box, width, depth, rule, fresh, min_visible_px, merge_ratio, merge_hold_frames,
                          depth_gate, intrinsics, cam_xform_w, body_q, bodies_per_world, target_body, labels, blobs,
                          track, track_held, moments, blob_count)


def depth_step(pcfg) -> float:
    """`PerceptionConfig.blob_depth_step_m` as the kernel takes it (None: no depth edge, any step)."""
    return 1.0e30 if pcfg.blob_depth_step_m is None else float(pcfg.blob_depth_step_m)


def launch_select_target_blob(color, depth, roi, env_mask, intrinsics, target_hue_deg, pcfg, fresh: bool,
                              cam_xform_w, body_q, bodies_per_world: int, target_body: int, labels, blobs, track,
                              track_held, moments, blob_count, prim_cam=None, prim_bounds=None,
                              near_clip: float = 0.0) -> None:
    """Launcher of `select_target_blob`; `pcfg` is a `PerceptionConfig` (its `blob` rule, not `merged`). With
    `prim_cam` and `prim_bounds` (`project_primitives`'s) it draws the frame as it goes."""
    wp.launch(select_target_blob, dim=color.shape[0],
              inputs=[color, depth, roi, env_mask, intrinsics, float(target_hue_deg), float(pcfg.hue_tolerance_deg),
                      float(pcfg.min_chroma), depth_step(pcfg), BLOB_RULES[pcfg.blob], int(fresh),
                      int(pcfg.min_visible_px),
                      float(pcfg.merge_ratio), int(pcfg.merge_hold_frames), float(pcfg.depth_gate), cam_xform_w, body_q,
                      int(bodies_per_world), int(target_body), prim_cam, prim_bounds, float(near_clip), labels, blobs,
                      track, track_held],
              outputs=[moments, blob_count], device=color.device)
