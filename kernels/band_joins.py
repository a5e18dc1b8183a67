"""The bands' joins (`newton_servo.kernels.blob_rows`, step 2): each band's first row joins the row above, the band
before's last, with Playne and Hawick's lock-free union-find (atomic min on the larger root), so the bands' sets
become the image's components. Where the bands on either side of an edge are one set each (a target's blob: most
frames), one near pair joins them; else every mask pixel of the row joins its near upper neighbours, less those a
chain of joins already links.
"""

from __future__ import annotations

import warp as wp

from newton_servo.kernels.components import find_root


@wp.func
def band_rows(box: wp.vec4i, b: int, bands: int):
    """Band b's first and last ROI rows, of `bands` near-equal runs of consecutive rows (first > last: empty)."""
    h = box[3] - box[1] + 1
    size = int(0)
    if h > 0:
        size = (h + bands - 1) // bands
    j_first = box[1] + b * size
    return j_first, wp.min(j_first + size - 1, box[3])


@wp.func
def unite(labels: wp.array2d[wp.int32], env: int, a: int, b: int) -> int:
    """Lock-free union of the sets of pixels a and b: the larger root links to the smaller by an atomic min; where
    another thread linked it first, go on from the root it now has. Returns 1 where it linked two sets (a link made
    while the larger was still a root: the smaller, a root when found, can since only have linked to a smaller one,
    so the two were apart), 0 where they were one already."""
    ra = int(a)
    rb = int(b)
    linked = int(0)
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
            return linked
        if done:
            linked = 1
    return linked


@wp.func
def near_above(labels: wp.array2d[wp.int32], depth: wp.array3d[wp.float32], env: int, q: int, j: int, i: int,
               z: float, depth_step_m: float) -> bool:
    """Whether pixel q (row j, column i) is in the mask and within `depth_step_m` of depth z."""
    return labels[env, q] >= 0 and wp.abs(depth[env, j, i] - z) <= depth_step_m


@wp.func
def join_pixel_above(labels: wp.array2d[wp.int32], depth: wp.array3d[wp.float32], env: int, box: wp.vec4i, j: int,
                     i: int, width: int, depth_step_m: float) -> int:
    """Mask pixel (i, j) joins its near NW, N and NE neighbours, but where a chain already links it to one (module
    doc): W in p's run joined its own N and NE (p's NW and N) where near W's depth; an upper neighbour in the run of
    one p is linked to (NW for N, N for NE) is linked through that run. Returns the links made between two sets."""
    p = j * width + i
    z = depth[env, j, i]
    links = int(0)
    w_run = bool(False)
    z_w = float(0.0)
    nw = bool(False)
    if i > box[0]:
        w_run = near_above(labels, depth, env, p - 1, j, i - 1, z, depth_step_m)
        z_w = depth[env, j, i - 1]
        nw = near_above(labels, depth, env, p - width - 1, j - 1, i - 1, z, depth_step_m)
        if nw and not (w_run and wp.abs(depth[env, j - 1, i - 1] - z_w) <= depth_step_m):
            links += unite(labels, env, p, p - width - 1)
    z_n = depth[env, j - 1, i]
    n = near_above(labels, depth, env, p - width, j - 1, i, z, depth_step_m)
    if n:
        by_w = w_run and wp.abs(z_n - z_w) <= depth_step_m
        by_nw = nw and wp.abs(z_n - depth[env, j - 1, i - 1]) <= depth_step_m
        if not (by_w or by_nw):
            links += unite(labels, env, p, p - width)
    if i < box[2]:
        if near_above(labels, depth, env, p - width + 1, j - 1, i + 1, z, depth_step_m):
            if not (n and wp.abs(depth[env, j - 1, i + 1] - z_n) <= depth_step_m):
                links += unite(labels, env, p, p - width + 1)
    return links


@wp.func
def join_first_near_pair(labels: wp.array2d[wp.int32], depth: wp.array3d[wp.float32], env: int, box: wp.vec4i, j: int,
                         width: int, depth_step_m: float) -> int:
    """The first mask pixel of row j (in raster order) with a near mask neighbour NW, N or NE joins it, and no other:
    where the bands on either side of the row's top edge are one set each, one such pair joins them (every path
    between the two bands crosses this edge, so no other band's join links them). Returns the links made: 1, or 0
    where no pair is near."""
    for i in range(box[0], box[2] + 1):
        p = j * width + i
        if labels[env, p] >= 0:
            z = depth[env, j, i]
            for ii in range(wp.max(i - 1, box[0]), wp.min(i + 1, box[2]) + 1):
                if near_above(labels, depth, env, p - width + ii - i, j - 1, ii, z, depth_step_m):
                    return unite(labels, env, p, p - width + ii - i)
    return 0


@wp.kernel
def join_band_tops(
    depth: wp.array3d[wp.float32],
    roi: wp.array[wp.vec4i],
    env_mask: wp.array[wp.int32],
    depth_step_m: float,
    bands: int,
    band_sets: wp.array2d[wp.int32],
    labels: wp.array2d[wp.int32],
    sets: wp.array[wp.int32],
):
    """Thread (env, b), b > 0: band b's first row joins the row above (band b - 1's last): nothing where either band
    has no mask pixels; where each is one set (the common frame), its first near pair (`join_first_near_pair`); else
    each mask pixel of the row (`join_pixel_above`). The links made come off the image's sets. (One thread a pixel
    instead, tried on one H100: 1.5 ms a launch at 262,144 environments against 0.44, and slower at 4,096 too.)"""
    env, b = wp.tid()
    if b == 0:
        return
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    box = roi[env]
    j, j_last = band_rows(box, b, bands)
    if j > j_last:
        return
    below = band_sets[env, b]
    above = band_sets[env, b - 1]
    if below == 0 or above == 0:
        return
    width = depth.shape[2]
    links = int(0)
    if below == 1 and above == 1:
        links = join_first_near_pair(labels, depth, env, box, j, width, depth_step_m)
    else:
        for i in range(box[0], box[2] + 1):
            if labels[env, j * width + i] >= 0:  # mask membership never changes here (unions relink roots only)
                links += join_pixel_above(labels, depth, env, box, j, i, width, depth_step_m)
    if links > 0:
        wp.atomic_sub(sets, env, links)
