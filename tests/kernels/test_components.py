"""The mask's 8-connected components on the device (`newton_servo.kernels.components`, one thread per environment,
and `newton_servo.kernels.blob_rows`, by rows) against `scipy.ndimage.label`, the two paths against each other bit for
bit, the selection rules, and a decoy crossing in the environment: `merged` loses the target, `nearest` keeps it."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from scipy import ndimage

from newton_servo.config import PerceptionConfig
from newton_servo.kernels.blob_rows import MIN_BANDS, RowScratch, gpu_bands, launch_select_blob
from newton_servo.kernels.components import MAX_BLOBS
from newton_servo.sim.model import pack_rgb

RED = pack_rgb((1.0, 0.0, 0.0))
H, W = 12, 16


def _targets(n, target_px=None, z=2.0, k=(20.0, 20.0, W / 2, H / 2)):
    """Camera transforms (identity: the camera frame is the world's, looking down -z) and target bodies (one body a
    world) that put the target's centre at pixel `target_px` (x, y) at forward depth z; the image centre by default."""
    x, y = (k[2], k[3]) if target_px is None else target_px
    pos = np.array([(x - k[2]) * z / k[0], -(y - k[3]) * z / k[1], -z], np.float32)
    body_q = np.tile(np.array([*pos, 0.0, 0.0, 0.0, 1.0], np.float32), (n, 1))
    cam = np.tile(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], np.float32), (n, 1))
    return wp.array(cam, dtype=wp.transform), wp.array(body_q, dtype=wp.transform)


class Tracker:
    """The blob rule over a sequence of frames of n environments, its state kept between them; `by_rows`: the row
    kernels (a GPU's) instead of one thread per environment (a CPU's), with `threads` per environment if given."""

    def __init__(self, n, rule, k=(20.0, 20.0, W / 2, H / 2), by_rows=False, threads=None, h=H, w=W, **pcfg):
        self.n, self.k, self.cfg, self.by_rows = n, k, PerceptionConfig(blob=rule, **pcfg), by_rows
        self.threads, self.h, self.w = threads, h, w
        self.labels = wp.zeros((n, h * w), dtype=wp.int32)
        self.rows = RowScratch(n, h)
        self.blobs = wp.zeros((n, MAX_BLOBS), dtype=wp.vec4)
        self.track = wp.zeros(n, dtype=wp.vec4)
        self.held = wp.zeros(n, dtype=wp.int32)
        self.moments = wp.zeros(n, dtype=wp.vec4)
        self.count = wp.zeros(n, dtype=wp.int32)

    def __call__(self, mask, depth, roi=None, fresh=False, target_px=None, target_z=2.0):
        n = self.n
        color = np.where(mask, RED, 0).astype(np.uint32)
        roi = np.tile([0, 0, self.w - 1, self.h - 1], (n, 1)).astype(np.int32) if roi is None else roi
        cam, body_q = _targets(n, target_px, target_z, self.k)
        launch_select_blob(wp.array(color, dtype=wp.uint32), wp.array(depth, dtype=wp.float32),
                           wp.array(roi, dtype=wp.vec4i), wp.empty(0, dtype=wp.int32),
                           wp.array(np.tile(np.array(self.k, np.float32), (n, 1)), dtype=wp.vec4), 0.0, self.cfg, fresh,
                           cam, body_q, 1, 0, self.labels, self.blobs, self.rows, self.track, self.held, self.moments,
                           self.count, by_rows=self.by_rows, threads=self.threads)
        return {"moments": self.moments.numpy(), "count": self.count.numpy(), "blobs": self.blobs.numpy(),
                "track": self.track.numpy()}


def _run(mask, depth, roi, rule, by_rows=False, threads=None, **pcfg):
    return Tracker(mask.shape[0], rule, by_rows=by_rows, threads=threads, **pcfg)(mask, depth, roi)


def _components(mask, depth, step=None):
    """The 8-connected components (neighbours joined where their depths differ by at most `step`; scipy's
    `ndimage.label` without one), ordered by their first pixel in raster order: moments (count, sx, sy, sd)."""
    if step is None:
        lab, n = ndimage.label(mask, structure=np.ones((3, 3)))
    else:  # a breadth-first search over the pixel graph
        lab, n = np.zeros(mask.shape, int), 0
        for j0, i0 in zip(*np.nonzero(mask), strict=True):
            if lab[j0, i0]:
                continue
            n += 1
            lab[j0, i0], todo = n, [(j0, i0)]
            while todo:
                j, i = todo.pop()
                for jj in range(max(j - 1, 0), min(j + 2, mask.shape[0])):
                    for ii in range(max(i - 1, 0), min(i + 2, mask.shape[1])):
                        if mask[jj, ii] and not lab[jj, ii] and abs(depth[jj, ii] - depth[j, i]) <= step:
                            lab[jj, ii] = n
                            todo.append((jj, ii))
    jj, ii = np.mgrid[:mask.shape[0], :mask.shape[1]]
    comps = []
    for c in range(1, n + 1):
        at = lab == c
        comps.append((np.flatnonzero(at.ravel())[0], np.array([at.sum(), (ii[at] + 0.5).sum(), (jj[at] + 0.5).sum(),
                                                               depth[at].sum()])))
    return [m for _, m in sorted(comps, key=lambda t: t[0])]


def _roi_components(mask, depth, roi, step=None):
    """`_components` of one environment's mask inside its ROI (x0, y0, x1, y1 inclusive): nothing outside counts."""
    x0, y0, x1, y1 = roi
    sub = np.zeros_like(mask)
    sub[y0:y1 + 1, x0:x1 + 1] = mask[y0:y1 + 1, x0:x1 + 1]
    return _components(sub, depth, step)


@pytest.mark.parametrize("by_rows,threads", [(False, None), (True, None), (True, 3), (True, H)],
                         ids=["per-env", "by-rows", "by-rows-3-bands", "by-rows-a-band-a-row"])
@pytest.mark.parametrize("kind,density,step", [("random", 0.15, None), ("random", 0.35, None), ("random", 0.55, None),
                                               ("grid", 0.8, None), ("random", 0.55, 0.3), ("random", 0.8, 0.3)])
def test_components_match_scipy_label_with_8_connectivity(kind, density, step, by_rows, threads):
    """Without a depth step, scipy's 8-connected labels; with one, a search that joins only neighbours whose depths
    are within it (depths here are levels 0.25 m apart with some noise, so many neighbours part). With 3 bands an
    environment (or one a row) the band kernels join the bands' rows out of raster order, as a GPU's may; their count
    of components is the bands' sets less the links that joined them."""
    rng = np.random.default_rng(int(density * 100))
    n = 40
    mask = rng.random((n, H, W)) < density
    if kind == "grid":  # isolated pixels, two apart: more components than are kept
        mask[:, 1::2, :] = False
        mask[:, :, 1::2] = False
    if step is None:
        depth = rng.uniform(1, 4, (n, H, W)).astype(np.float32)
    else:
        depth = (1.0 + 0.25 * rng.integers(0, 3, (n, H, W)) + rng.uniform(-0.02, 0.02, (n, H, W))).astype(np.float32)
    roi = np.tile([0, 0, W - 1, H - 1], (n, 1)).astype(np.int32)
    roi[n // 2:] = [3, 2, 12, 9]  # the second half: a ROI inside the frame (nothing outside it counts)
    got = _run(mask, depth, roi, "largest", by_rows, threads, blob_depth_step_m=step)
    for e in range(n):
        comps = _roi_components(mask[e], depth[e], roi[e], step)
        assert got["count"][e] == len(comps)
        kept = comps[:MAX_BLOBS]
        np.testing.assert_allclose(got["blobs"][e, :len(kept)], np.array(kept).reshape(-1, 4), rtol=1e-5)
        if kept:
            sizes = [c[0] for c in kept]
            np.testing.assert_allclose(got["moments"][e], kept[int(np.argmax(sizes))], rtol=1e-5)
        else:
            assert not got["moments"][e].any()
    assert got["count"].max() > MAX_BLOBS or kind != "grid"  # the grid overflows the kept components


@pytest.mark.parametrize("by_rows,threads", [(False, None), (True, 3)], ids=["per-env", "by-rows-3-bands"])
def test_components_of_a_region_wider_than_64_pixels_match_scipy(by_rows, threads):
    """ROIs wider than the 64-pixel frames of the default camera (90 and 64 columns): scipy's 8-connected components
    (a variant that kept the row above's mask as 64 bits was tried and measured slower; this test guarded its
    fallback past 64 columns and stays as one of a wide frame)."""
    rng = np.random.default_rng(3)
    n, h, w = 12, 10, 90
    mask = rng.random((n, h, w)) < 0.45
    depth = rng.uniform(1, 4, (n, h, w)).astype(np.float32)
    roi = np.tile([0, 0, w - 1, h - 1], (n, 1)).astype(np.int32)
    roi[n // 2:] = [5, 1, 68, h - 1]  # 64 columns
    got = Tracker(n, "largest", by_rows=by_rows, threads=threads, h=h, w=w, blob_depth_step_m=None)(mask, depth, roi)
    for e in range(n):
        assert got["count"][e] == len(_roi_components(mask[e], depth[e], roi[e])), e


def _blobs(rng, n):
    """Masks of 1-3 discs each (radius 1-5 px, one of three depths), and a few of two one-pixel diagonal lines that
    meet or pass at one corner: bands of one set each on both sides of most band edges, the joins' short cut."""
    jj, ii = np.mgrid[:H, :W]
    mask, depth = np.zeros((n, H, W), bool), np.full((n, H, W), 9.0, np.float32)
    for e in range(n):
        if e % 8 == 7:  # two diagonals, touching at a corner or a pixel apart
            j0, gap = rng.integers(2, H - 4), rng.integers(0, 2)
            for t in range(4):
                mask[e, j0 - t, 3 + t] = True
                mask[e, j0 + 1 + t, 3 + gap + 4 + t] = True
            depth[e][mask[e]] = 2.0
            continue
        for _ in range(rng.integers(1, 4)):
            cy, cx, r = rng.uniform(0, H), rng.uniform(0, W), rng.uniform(1.0, 5.0)
            disc = (jj + 0.5 - cy) ** 2 + (ii + 0.5 - cx) ** 2 <= r * r
            mask[e] |= disc
            depth[e][disc] = rng.choice([1.5, 2.0, 3.0])
    return mask, depth


@pytest.mark.parametrize("threads", [3, 5, H], ids=["3-bands", "5-bands", "a-band-a-row"])
@pytest.mark.parametrize("step", [None, 0.3], ids=["mask-only", "depth-step"])
def test_the_bands_joins_of_blobs_match_scipy(threads, step):
    """Blobs (discs, some touching, at one of three depths; diagonals that meet at a corner across a band edge): the
    bands' components against scipy's (or the depth-step search's). Here most band edges have one set on each side,
    where the joins take their first near pair and stop; a join that looked only straight up, or missed a pair, or
    linked the sets twice, miscounts."""
    rng = np.random.default_rng(19 + threads)
    n = 64
    mask, depth = _blobs(rng, n)
    roi = np.tile([0, 0, W - 1, H - 1], (n, 1)).astype(np.int32)
    roi[1::4] = [2, 1, 13, 10]
    got = _run(mask, depth, roi, "largest", True, threads, blob_depth_step_m=step)
    per_env = _run(mask, depth, roi, "largest", False, None, blob_depth_step_m=step)
    for e in range(n):
        comps = _roi_components(mask[e], depth[e], roi[e], step)
        assert got["count"][e] == len(comps), e
        np.testing.assert_allclose(got["blobs"][e, :len(comps)], np.array(comps).reshape(-1, 4), rtol=1e-5)
    np.testing.assert_array_equal(got["count"], per_env["count"])
    assert (got["count"] == 1).sum() > n // 4 and got["count"].max() >= 2


def test_the_row_kernels_give_the_per_environment_kernels_results_bit_for_bit():
    """Both paths over 30 frames of 48 environments, nearest, with ROIs, depth steps and blobs that move, merge and
    part (random squares at two depths on sparse noise): the same moments, components, counts and tracks, exactly."""
    rng = np.random.default_rng(7)
    n = 48
    trackers = [Tracker(n, "nearest", by_rows=b, blob_depth_step_m=0.3) for b in (False, True)]
    for frame in range(30):
        mask = rng.random((n, H, W)) < 0.04
        depth = np.full((n, H, W), 3.0, np.float32) + rng.uniform(-0.05, 0.05, (n, H, W)).astype(np.float32)
        for _ in range(3):
            j, i, a = rng.integers(0, H - 3), rng.integers(0, W - 3), rng.integers(2, 5)
            mask[:, j:j + a, i:i + a] = True
            depth[:, j:j + a, i:i + a] = rng.choice([2.0, 3.0])
        roi = np.tile([0, 0, W - 1, H - 1], (n, 1)).astype(np.int32)
        roi[::3] = [2, 1, 13, 10]
        got = [t(mask, depth, roi, fresh=frame == 0, target_px=(8.5, 6.5), target_z=3.0) for t in trackers]
        for key in ("moments", "count", "blobs", "track"):
            if key == "blobs":  # only the kept components are defined
                for e in range(n):
                    c = min(int(got[0]["count"][e]), MAX_BLOBS)
                    np.testing.assert_array_equal(got[1][key][e, :c], got[0][key][e, :c], err_msg=f"{key} {frame}")
            else:
                np.testing.assert_array_equal(got[1][key], got[0][key], err_msg=f"{key} {frame}")
        assert got[0]["count"].max() > 1


def test_the_default_bands_on_a_gpu_are_one_a_row_at_4096_and_never_below_16():
    """`gpu_bands`: 48 bands of one row at 4,096 environments of 48 rows, 16 at 262,144 and beyond (the rasteriser's
    rule gives 8 there; 16 measured faster with the joins' short cut), never more than the rows."""
    assert MIN_BANDS == 16
    assert [gpu_bands(48, n) for n in (1, 4096, 16384, 65536, 262144, 1 << 22)] == [48, 48, 48, 16, 16, 16]
    assert gpu_bands(12, 262144) == 12


@pytest.mark.skipif(not wp.is_cuda_available(), reason="CUDA only")
def test_the_row_kernels_on_a_gpu_give_the_cpus_components():
    """On CUDA (the row kernels, the default there) against the CPU's per-environment kernel, on random masks and on
    blobs: the same counts, components and tracks, the moments equal up to the order of their atomic sums."""
    rng = np.random.default_rng(11)
    n = 256
    mask = rng.random((n, H, W)) < 0.45
    depth = (1.0 + 0.25 * rng.integers(0, 3, (n, H, W))).astype(np.float32)
    blobs, blob_depth = _blobs(rng, n)  # the second half: blobs (the joins' short cut between single sets)
    mask[n // 2:], depth[n // 2:] = blobs[n // 2:], blob_depth[n // 2:]
    got = {}
    for dev in ("cpu", "cuda:0"):
        with wp.ScopedDevice(dev):
            got[dev] = Tracker(n, "largest", by_rows=None, blob_depth_step_m=0.3)(mask, depth)
    np.testing.assert_array_equal(got["cuda:0"]["count"], got["cpu"]["count"])
    for e in range(n):
        c = min(int(got["cpu"]["count"][e]), MAX_BLOBS)
        np.testing.assert_allclose(got["cuda:0"]["blobs"][e, :c], got["cpu"]["blobs"][e, :c], rtol=1e-6)
    np.testing.assert_allclose(got["cuda:0"]["moments"], got["cpu"]["moments"], rtol=1e-6)


def _squares(n, *squares):
    """n copies of a mask with the given squares (row, column, side, depth) on a depth image."""
    mask, depth = np.zeros((n, H, W), bool), np.full((n, H, W), 9.0, np.float32)
    for j, i, a, z in squares:
        mask[:, j:j + a, i:i + a] = True
        depth[:, j:j + a, i:i + a] = z
    return mask, depth


def test_nearest_starts_on_the_target_then_takes_the_blob_nearest_its_track():
    big, small = (1, 1, 4, 2.0), (7, 11, 3, 2.0)  # 16 px top left, 9 px bottom right, at the same depth
    track = Tracker(2, "nearest")
    # the first frame: the target (the small one) is designated by its ground-truth centre, not the largest
    got = track(*_squares(2, big, small), fresh=True, target_px=(12.5, 8.5))
    assert got["moments"][0][0] == 9
    np.testing.assert_allclose(got["track"][0], [12.5, 8.5, 2.0, 9.0])
    # the next frames follow the small one as it moves towards the big one, and a loss keeps the reference
    assert track(*_squares(2, big, (6, 9, 3, 2.0)))["moments"][0][0] == 9
    assert track(*_squares(2))["moments"][0][0] == 0
    assert track(*_squares(2, big, (6, 9, 3, 2.0)))["moments"][0][1] == pytest.approx(9 * 10.5)
    # without a reference (a target behind the camera at the start): the largest
    fresh = Tracker(1, "nearest")
    assert fresh(*_squares(1, big, small), fresh=True, target_z=-1.0)["moments"][0][0] == 16


def test_nearest_tells_a_same_colour_object_by_its_depth():
    """Two blobs as far from the reference in the image, one at its depth, one 1 m in front: the one at its depth;
    the one in front alone (hiding the target): not seen, and the reference stays."""
    track = Tracker(1, "nearest")
    track(*_squares(1, (4, 6, 3, 3.0)), fresh=True, target_px=(7.5, 5.5), target_z=3.0)
    got = track(*_squares(1, (1, 6, 3, 3.0), (7, 6, 3, 2.0)))
    assert got["moments"][0][2] == pytest.approx(9 * 2.5)  # the upper one, at the reference's depth
    got = track(*_squares(1, (3, 5, 4, 2.0)))
    assert got["moments"][0][0] == 0
    np.testing.assert_allclose(got["track"][0], [7.5, 2.5, 3.0, 9.0])


def test_a_same_colour_object_in_front_is_its_own_component():
    """Touching squares 1 m apart in depth: two components with a depth step, one without."""
    mask, depth = _squares(1, (2, 2, 4, 3.0), (2, 6, 4, 2.0))
    assert _run(mask, depth, None, "largest")["count"][0] == 2
    assert _run(mask, depth, None, "largest", blob_depth_step_m=None)["count"][0] == 1


def test_nearest_keeps_its_reference_through_a_merge_at_the_same_depth():
    """A decoy at the target's depth touches it (one component of twice the pixels: not seen, the reference kept),
    then parts on the side the merged centroid leaned to: the target is taken again, not the decoy."""
    track = Tracker(1, "nearest")
    target = (4, 4, 3, 2.0)
    track(*_squares(1, target, (4, 9, 3, 2.0)), fresh=True, target_px=(5.5, 5.5))
    merged = track(*_squares(1, target, (4, 7, 3, 2.0)))
    assert merged["count"][0] == 1 and merged["moments"][0][0] == 0
    np.testing.assert_allclose(merged["track"][0], [5.5, 5.5, 2.0, 9.0])
    parted = track(*_squares(1, (4, 3, 3, 2.0), (4, 7, 3, 2.0)))  # both moved: the decoy is nearer the merged centroid
    assert parted["moments"][0][1] == pytest.approx(9 * 4.5)
    # the decoy gone and the target nearer, 16 px at 1.7 m (more than 1.5 x 9, less than 1.5 x 9 x (2 / 1.7)^2): no
    # merge, for its pixels grew as the square of the inverse depth
    near = track(*_squares(1, (4, 3, 4, 1.7)))
    assert near["moments"][0][0] == 16


@pytest.mark.parametrize("perception", ["rasterised", "raytraced"])
def test_a_decoy_crossing_breaks_merged_and_nearest_keeps_the_target(perception, tmp_path):
    """A target crossing the view above a same-colour decoy (apart in the image): with `nearest` every frame's cue is
    the target's own (the cue of the same pose with no decoy); `merged` pulls it towards the decoy."""
    from conftest import make_env
    from newton_servo.sim.scene import DistractorSpec, SceneSpec, author_scene

    decoy = author_scene(SceneSpec(distractors=(DistractorSpec("decoy", "sphere", 0.18, (3.0, 0.0, 0.75),
                                                               (1.0, 0.0, 0.0)),)), tmp_path / "decoy.usda")
    alone = author_scene(SceneSpec(), tmp_path / "alone.usda")
    common = {"reset.lin_vel_range_mps": 0.0, "reset.yaw_range_rad": 0.0, "perception.mode": perception}
    envs = {rule: make_env(1, "cpu", **common, **{"scene.usd_path": str(decoy), "perception.blob": rule})
            for rule in ("merged", "nearest")}
    truth_env = make_env(1, "cpu", **common, **{"scene.usd_path": str(alone)})
    drone = np.array([[0.0, 0.0, 1.5]])
    off = {rule: [] for rule in envs}
    for k, y in enumerate(np.linspace(1.2, -1.2, 13)):
        target = np.array([[3.0, y, 1.5]])
        truth = truth_env.place(drone, target)["policy"].numpy()  # noqa: F841 (the cue below)
        want = truth_env.perception.cue.numpy()[0]
        assert want[3] == 1.0
        for rule, env in envs.items():
            env.place(drone, target, fresh=k == 0)
            off[rule].append(np.abs(env.perception.cue.numpy()[0, :2] - want[:2]).max())
    assert max(off["nearest"]) < 1e-6
    assert min(off["merged"]) > 0.03  # the merged centroid sits between the two blobs all along


@pytest.mark.parametrize("perception", ["rasterised", "raytraced"])
def test_lock_says_whether_the_cue_is_on_the_true_target(perception, tmp_path):
    """The ground-truth lock: 1 for the target alone in view; 0 where `largest` takes a bigger same-colour decoy, and
    where `merged` puts the centroid between the two; an episode record counts the locked visible steps."""
    from conftest import make_env
    from newton_servo.sim.scene import DistractorSpec, SceneSpec, author_scene

    big = author_scene(SceneSpec(distractors=(DistractorSpec("decoy", "sphere", 0.35, (3.0, -1.0, 1.5),
                                                             (1.0, 0.0, 0.0)),)), tmp_path / "big.usda")
    common = {"reset.lin_vel_range_mps": 0.0, "reset.yaw_range_rad": 0.0, "perception.mode": perception}
    drone, target = np.array([[0.0, 0.0, 1.5]] * 3), np.array([[3.0, 0.8, 1.5], [2.5, -0.3, 1.7], [3.5, 0.4, 1.2]])
    lock = {}
    for name, extra in {"alone": {}, "largest": {"scene.usd_path": str(big), "perception.blob": "largest"},
                        "merged": {"scene.usd_path": str(big)}}.items():
        env = make_env(3, "cpu", **common, **extra)
        env.place(drone, target)
        assert env.perception.cue.numpy()[0, 3] == 1.0
        lock[name] = env.perception.on_target.numpy()
    np.testing.assert_array_equal(lock["alone"], [1.0, 1.0, 1.0])
    assert lock["largest"][0] == 0.0 and lock["merged"][0] == 0.0
    # the record: one step of the first environment, visible and locked
    from newton_servo.evaluation.protocol import run_metrics
    from newton_servo.kernels.records import EPISODE_FIELDS, FIELD

    rec = np.zeros((2, EPISODE_FIELDS))
    rec[:, FIELD["visible_steps"]] = [10, 30]
    rec[:, FIELD["locked_steps"]] = [10, 20]
    assert run_metrics(rec)["lock"] == pytest.approx(30 / 40)
