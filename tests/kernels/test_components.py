"""The mask's 8-connected components on the device (`newton_servo.kernels.components`) against
`scipy.ndimage.label`, the selection rules, and a decoy crossing in the environment: `merged` loses the target,
`nearest` keeps it."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from scipy import ndimage

from newton_servo.config import PerceptionConfig
from newton_servo.kernels.components import MAX_BLOBS, launch_select_target_blob
from newton_servo.sim.model import pack_rgb

RED = pack_rgb((1.0, 0.0, 0.0))
H, W = 12, 16


def _run(mask, depth, roi, rule, prev=None, fresh=False, k=(20.0, 20.0, W / 2, H / 2)):
    n = mask.shape[0]
    color = np.where(mask, RED, 0).astype(np.uint32)
    arr = lambda x, dt: wp.array(x, dtype=dt)  # noqa: E731
    prev_cue = np.zeros((n, 4), np.float32) if prev is None else prev
    out = {"labels": wp.zeros((n, H * W), dtype=wp.int32), "blobs": wp.zeros((n, MAX_BLOBS), dtype=wp.vec4),
           "moments": wp.zeros(n, dtype=wp.vec4), "count": wp.zeros(n, dtype=wp.int32)}
    launch_select_target_blob(arr(color, wp.uint32), arr(depth, wp.float32), arr(roi, wp.vec4i),
                              wp.empty(0, dtype=wp.int32), arr(np.tile(np.array(k, np.float32), (n, 1)), wp.vec4), 0.0,
                              PerceptionConfig(blob=rule), fresh, arr(prev_cue, wp.vec4), out["labels"], out["blobs"],
                              out["moments"], out["count"])
    return {k_: v.numpy() for k_, v in out.items()}


def _components(mask, depth):
    """scipy's 8-connected components, ordered by their first pixel in raster order: moments (count, sx, sy, sd)."""
    lab, n = ndimage.label(mask, structure=np.ones((3, 3)))
    jj, ii = np.mgrid[:mask.shape[0], :mask.shape[1]]
    comps = []
    for c in range(1, n + 1):
        at = lab == c
        comps.append((np.flatnonzero(at.ravel())[0], np.array([at.sum(), (ii[at] + 0.5).sum(), (jj[at] + 0.5).sum(),
                                                               depth[at].sum()])))
    return [m for _, m in sorted(comps, key=lambda t: t[0])]


@pytest.mark.parametrize("kind,density", [("random", 0.15), ("random", 0.35), ("random", 0.55), ("grid", 0.8)])
def test_components_match_scipy_label_with_8_connectivity(kind, density):
    rng = np.random.default_rng(int(density * 100))
    n = 40
    mask = rng.random((n, H, W)) < density
    if kind == "grid":  # isolated pixels, two apart: more components than are kept
        mask[:, 1::2, :] = False
        mask[:, :, 1::2] = False
    depth = rng.uniform(1, 4, (n, H, W)).astype(np.float32)
    roi = np.tile([0, 0, W - 1, H - 1], (n, 1)).astype(np.int32)
    roi[n // 2:] = [3, 2, 12, 9]  # the second half: a ROI inside the frame (nothing outside it counts)
    got = _run(mask, depth, roi, "largest")
    for e in range(n):
        x0, y0, x1, y1 = roi[e]
        sub = np.zeros_like(mask[e])
        sub[y0:y1 + 1, x0:x1 + 1] = mask[e, y0:y1 + 1, x0:x1 + 1]
        comps = _components(sub, depth[e])
        assert got["count"][e] == len(comps)
        kept = comps[:MAX_BLOBS]
        np.testing.assert_allclose(got["blobs"][e, :len(kept)], np.array(kept).reshape(-1, 4), rtol=1e-5)
        if kept:
            sizes = [c[0] for c in kept]
            np.testing.assert_allclose(got["moments"][e], kept[int(np.argmax(sizes))], rtol=1e-5)
        else:
            assert not got["moments"][e].any()
    assert got["count"].max() > MAX_BLOBS or kind != "grid"  # the grid overflows the kept components


def test_nearest_takes_the_blob_nearest_the_previous_cue_and_largest_without_one():
    mask = np.zeros((3, H, W), bool)
    mask[:, 1:5, 1:5] = True  # 16 px, top left
    mask[:, 7:10, 11:14] = True  # 9 px, bottom right
    depth = np.ones((3, H, W), np.float32)
    roi = np.tile([0, 0, W - 1, H - 1], (3, 1)).astype(np.int32)
    k = (20.0, 20.0, W / 2, H / 2)
    small = np.array([12.5 - k[2], 8.5 - k[3]]) / np.array([W, H])  # the small blob's centroid as a cue
    prev = np.array([[*small, 0.5, 1.0], [*small, 0.5, 0.0], [*small, 0.5, 1.0]], np.float32)
    got = _run(mask, depth, roi, "nearest", prev=prev, k=k)
    assert got["moments"][0][0] == 9  # near the previous cue
    assert got["moments"][1][0] == 16  # previous cue not visible: the largest
    assert _run(mask, depth, roi, "nearest", prev=prev, fresh=True, k=k)["moments"][0][0] == 16  # a fresh episode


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
