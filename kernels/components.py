"""The blob a cue is taken from (issue 27): 8-connected components of the target-colour mask, per environment on the
device (both perception paths), and a selection rule.

`select_target_blob` (one thread per environment, over its ROI) labels the mask in two raster passes with a
union-find whose roots are each component's first pixel (links go to the smaller index), then numbers the
components in raster order of their first pixel and sums each one's moments (count, sum x, sum y, sum depth). Up to
`MAX_BLOBS` components are kept per image; pixels of further ones are left out (counted in `blob_count`). The
selected component's moments become the cue (`finalize_cues`), so u, v, d are of one blob, not of every
target-coloured pixel:

- `largest`: the component with the most pixels (the first in raster order on a tie);
- `nearest`: the component whose centroid is nearest the previous cue's (tracks through a decoy that leaves the
  target's blob), `largest` where there is no previous cue (not visible, or a fresh episode).

`merged` (every mask pixel, one centroid: SPEC 2's, the paper's study) does not come here.
"""

from __future__ import annotations

import warp as wp

from newton_servo.kernels.cues import matches_target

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
def join(labels: wp.array2d[wp.int32], env: int, a: int, b: int):
    """Union of the sets of pixels a and b: the larger root links to the smaller (roots stay first pixels)."""
    ra = find_root(labels, env, a)
    rb = find_root(labels, env, b)
    if ra < rb:
        labels[env, rb] = ra
    elif rb < ra:
        labels[env, ra] = rb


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
    rule: int,
    fresh: int,
    prev_cue: wp.array[wp.vec4],
    # scratch
    labels: wp.array2d[wp.int32],
    blobs: wp.array2d[wp.vec4],
    # outputs
    moments: wp.array[wp.vec4],
    blob_count: wp.array[wp.int32],
):
    """One thread per environment: the mask's components in its ROI, and the selected one's moments (module doc).
    `prev_cue` is the cue before this frame's (read here, written after by `finalize_cues`); `fresh` 1 ignores it."""
    env = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    height = color.shape[1]
    width = color.shape[2]
    box = roi[env]
    # pass 1: union-find over the mask, 8-connected. Of the neighbours before it in raster order, N alone joins a
    # pixel where it is in the mask (W, NW and NE touch N); else W or NW (they touch each other), and NE.
    last = wp.uint32(0)
    last_match = bool(False)  # colour 0 (nothing drawn) never matches
    for j in range(box[1], box[3] + 1):
        for i in range(box[0], box[2] + 1):
            p = j * width + i
            c = color[env, j, i]
            if c != last:  # neighbouring pixels mostly share a colour: test each new one once
                last = c
                last_match = matches_target(c, target_hue_deg, hue_tol_deg, min_chroma)
            if not last_match:
                labels[env, p] = -1
                continue
            labels[env, p] = p
            up = j > box[1]
            if up and labels[env, p - width] >= 0:
                join(labels, env, p, p - width)
                continue
            if i > box[0] and labels[env, p - 1] >= 0:
                join(labels, env, p, p - 1)
            elif up and i > box[0] and labels[env, p - width - 1] >= 0:
                join(labels, env, p, p - width - 1)
            if up and i < box[2] and labels[env, p - width + 1] >= 0:
                join(labels, env, p, p - width + 1)
    # pass 2: number the components by their first pixel, sum each one's moments
    count = int(0)
    extra = int(0)
    for j in range(box[1], box[3] + 1):
        for i in range(box[0], box[2] + 1):
            p = j * width + i
            if labels[env, p] == -1:
                continue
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
            labels[env, p] = code
            k = -code - 2
            if k < MAX_BLOBS:
                blobs[env, k] = blobs[env, k] + wp.vec4(1.0, float(i) + 0.5, float(j) + 0.5, depth[env, j, i])
    blob_count[env] = count + extra
    if count == 0:
        moments[env] = wp.vec4(0.0, 0.0, 0.0, 0.0)
        return
    best = int(0)
    prev = prev_cue[env]
    if rule == 2 and fresh == 0 and prev[3] > 0.0:
        k0 = intrinsics[env]
        px = prev[0] * float(width) + k0[2]
        py = prev[1] * float(height) + k0[3]
        best_d = float(1.0e30)
        for k in range(count):
            b = blobs[env, k]
            dx = b[1] / b[0] - px
            dy = b[2] / b[0] - py
            d2 = dx * dx + dy * dy
            if d2 < best_d:
                best_d = d2
                best = k
    else:
        for k in range(1, count):
            if blobs[env, k][0] > blobs[env, best][0]:
                best = k
    moments[env] = blobs[env, best]


def launch_select_target_blob(color, depth, roi, env_mask, intrinsics, target_hue_deg, pcfg, fresh: bool, prev_cue,
                              labels, blobs, moments, blob_count) -> None:
    """Launcher of `select_target_blob`; `pcfg` is a `PerceptionConfig` (its `blob` rule, not `merged`)."""
    wp.launch(select_target_blob, dim=color.shape[0],
              inputs=[color, depth, roi, env_mask, intrinsics, float(target_hue_deg), float(pcfg.hue_tolerance_deg),
                      float(pcfg.min_chroma), BLOB_RULES[pcfg.blob], int(fresh), prev_cue],
              outputs=[labels, blobs, moments, blob_count], device=color.device)
