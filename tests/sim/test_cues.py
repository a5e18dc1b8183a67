"""The rasterised cue against the analytic projection of the sphere, visibility, occlusion, and the
agreement of the rasterised and ray-traced paths (SPEC 2)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import ellipse_centre_px, make_env, random_in_frame_targets
from newton_servo.config import SceneConfig
from newton_servo.sim.scene import DistractorSpec, SceneSpec, author_scene

MOUNT = np.array([0.06, 0.0, 0.0])
OCCLUDER = DistractorSpec(name="Occluder", shape="box", size_m=0.3, position_m=(2.0, 0.3, 1.5), color=(0.5, 0.5, 0.5))
"""A grey box that crosses the target's pixels as the drones move (the moving-scene tests below)."""
DECOY = DistractorSpec(name="Decoy", shape="sphere", size_m=0.2, position_m=(3.0, -0.4, 1.6), color=(1.0, 0.0, 0.0))
"""A same-colour sphere near the target, so the mask has two components in places."""


def cue_px(env):
    cue = env.perception.cue.numpy()
    w, h = env.perception.width, env.perception.height
    _, _, cx, cy = env.servo.scene.camera.intrinsics()
    return np.stack([cue[:, 0] * w + cx, cue[:, 1] * h + cy], 1), cue


def place_rel(env, rel):
    drone = np.tile([0.0, 0.0, 1.5], (env.num_envs, 1))
    env.place(drone, drone + MOUNT + rel)


def test_centroid_matches_analytic_projection(device):
    rng = np.random.default_rng(2)
    env = make_env(32, device)
    rel = random_in_frame_targets(rng, 32)
    place_rel(env, rel)
    px, cue = cue_px(env)
    k = env.servo.scene.camera.intrinsics()
    want = np.array([ellipse_centre_px(r, 0.25, k) for r in rel])
    assert (cue[:, 3] == 1.0).all()
    assert np.abs(px - want).max() < 0.5
    # d is the mean forward depth of the visible surface: between the front and the centre of the sphere
    depth = cue[:, 2] * env.cfg.perception.depth_range_m
    assert np.all(depth > rel[:, 0] - 0.25 - 1e-4) and np.all(depth < rel[:, 0])


def test_visibility_at_border_and_behind(device):
    n = 64
    env = make_env(n, device)
    k = env.servo.scene.camera.intrinsics()
    edge = 2.0 * 32.0 / k[0]  # lateral offset of the right frame edge at 2 m
    rel = np.zeros((n, 3))
    rel[:, 0] = 2.0
    rel[:, 1] = -np.linspace(edge - 0.1, edge + 0.3, n)  # sweep the target out over the right edge
    rel[-1] = [-2.0, 0.0, 0.0]  # behind the camera
    place_rel(env, rel)
    count = env.perception.pixel_count.numpy()
    cue = env.perception.cue.numpy()
    visible = cue[:, 3] == 1.0
    np.testing.assert_array_equal(visible, count >= env.cfg.perception.min_visible_px)
    assert np.all(cue[~visible, :3] == 0.0)  # the cue is zeroed when not visible
    assert np.any((count > 0) & ~visible)  # a sliver below the threshold is not visible
    assert count[-1] == 0 and not visible[-1]
    assert np.all(np.diff(count[:-1]) <= 0)  # fewer pixels as it leaves the frame
    assert np.all(cue[visible, 0] > 0.3)  # what remains is at the right edge (u near +0.5)


def _scene_with(tmp_path, name, **spec):
    path = tmp_path / name
    author_scene(SceneSpec(**spec), path)
    return {"scene": SceneConfig(usd_path=str(path))}


def test_occluding_box_hides_target(device, tmp_path):
    occluder = DistractorSpec(name="Occluder", shape="box", size_m=0.8, position_m=(1.5, 0.0, 1.5), color=(0.5, 0.5, 0.5))
    env = make_env(2, device, **_scene_with(tmp_path, "occ.usda", distractors=(occluder,)))
    env.place(np.tile([0.0, 0.0, 1.5], (2, 1)), np.array([[3.0, 0.0, 1.5], [3.0, 0.0, 2.6]]))
    cue = env.perception.cue.numpy()
    assert cue[0, 3] == 0.0  # wholly behind the box
    assert cue[1, 3] == 1.0  # above the box's silhouette: visible again


def test_cue_follows_green_target_not_red_decoy(device, tmp_path):
    decoy = DistractorSpec(name="Decoy", shape="box", size_m=0.4, position_m=(3.0, 0.7, 1.5), color=(1.0, 0.0, 0.0))
    env = make_env(1, device, **_scene_with(tmp_path, "green.usda", target_color=(0.0, 1.0, 0.0), distractors=(decoy,)))
    env.place(np.array([[0.0, 0.0, 1.5]]), np.array([[3.0, -0.5, 1.5]]))
    cue = env.perception.cue.numpy()[0]
    k = env.servo.scene.camera.intrinsics()
    want = ellipse_centre_px(np.array([3.0, -0.5, 0.0]) - MOUNT, 0.25, k)
    assert cue[3] == 1.0
    assert cue[0] * 64 + 32 == pytest.approx(want[0], abs=0.5)  # the green target, to the right (-y)


def test_rasterised_and_raytraced_agree(device):
    rng = np.random.default_rng(3)
    n = 24
    rel = random_in_frame_targets(rng, n - 4, margin_px=1.0)
    rel = np.concatenate([rel, [[-2.0, 0.0, 0.0], [2.0, 3.0, 0.0], [1.5, 0.0, -3.0], [6.0, 0.0, 0.0]]])
    yaw = rng.uniform(-0.3, 0.3, n)
    out = {}
    for mode in ("rasterised", "raytraced"):
        env = make_env(n, device, **{"perception.mode": mode})
        drone = np.tile([0.0, 0.0, 1.5], (n, 1))
        quat = np.stack([np.zeros(n), np.zeros(n), np.sin(yaw / 2), np.cos(yaw / 2)], 1)
        # rel is in the drone's (yawed) frame
        c, s = np.cos(yaw), np.sin(yaw)
        rel_w = np.stack([c * (rel[:, 0] + 0.06) - s * rel[:, 1], s * (rel[:, 0] + 0.06) + c * rel[:, 1], rel[:, 2]], 1)
        env.place(drone, drone + rel_w, drone_quat_xyzw=quat)
        out[mode] = (cue_px(env)[0], env.perception.cue.numpy(), env.perception.pixel_count.numpy())
    (px_r, cue_r, n_r), (px_t, cue_t, n_t) = out["rasterised"], out["raytraced"]
    np.testing.assert_array_equal(cue_r[:, 3], cue_t[:, 3])
    vis = cue_r[:, 3] == 1.0
    assert vis.sum() >= n - 4
    assert np.abs(px_r[vis] - px_t[vis]).max() < 1.0
    assert np.abs(cue_r[vis, 2] - cue_t[vis, 2]).max() * 5.0 < 0.05  # mean depth within 5 cm
    assert np.abs(n_r[vis] - n_t[vis]).max() <= 0.2 * n_r[vis].max()


@pytest.mark.parametrize("blob", ["merged", "nearest", "largest"])
def test_the_one_pass_frame_and_cue_equal_the_two_kernels(tmp_path, blob):
    """The rasterised frame with its cue in one pass (the default): the merged rule's moments (`rasterize_rows` with
    `moments`), or on the CPU the blob kernel drawing as it goes, against `render` then the cue's own kernel. Observations,
    rewards, pixel counts, colour and depth (and the blob rules' components and track) equal bit for bit over 40 steps
    of 24 environments moving about, with an occluder and a same-colour decoy drawn among the target's pixels."""
    import torch

    from newton_servo.sim.perception import Perception

    scene = _scene_with(tmp_path, "mixed.usda", distractors=(OCCLUDER, DECOY))

    def run(one_pass: bool):
        env = make_env(24, "cpu", **scene, **{"sim.cpu_graph": False, "perception.blob": blob})
        p = env.perception
        if not one_pass:
            p.render_moments = lambda state, cam, mask: Perception.render_moments(p, state, cam, mask)
            p.render_blob = lambda state, cam, mask, fresh: Perception.render_blob(p, state, cam, mask, fresh)
        g = torch.Generator().manual_seed(3)
        out = []
        for _ in range(40):
            a = (torch.rand(24, 4, generator=g) * 2 - 1) * 0.2
            a[:, 0] += env.hover_action
            obs, rew, _, _ = env.step(a)
            out.append([obs["policy"].numpy().copy(), rew.numpy().copy(), p.pixel_count.numpy().copy(),
                        p.color.numpy().copy(), p.depth.numpy().copy()]
                       + ([] if blob == "merged" else [p.blob_count.numpy().copy(), p.blobs.numpy().copy(),
                                                       p.track.numpy().copy(), p.track_held.numpy().copy()]))
        return out

    fused, two = run(True), run(False)
    for a, b in zip(fused, two, strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
    counts = np.stack([step[2] for step in fused])
    assert (counts > 0).mean() > 0.5  # the target is in view most of the time
    if blob != "merged":
        assert max(step[5].max() for step in fused) >= 2  # somewhere the mask had two components


@pytest.mark.parametrize("bands", [1, 4, 48])
def test_the_band_kernels_drawing_as_they_label_give_the_per_environment_kernels_cues(tmp_path, bands):
    """A GPU's blob path (`nearest` by bands of rows, the frame drawn as it is labelled) run on the CPU against the
    CPU's one thread per environment, 30 steps of 24 environments with an occluder and a same-colour decoy: the same
    frames, pixel counts, component counts and tracks' states; with one band the moments, observations and rewards
    bit for bit, with 4 or one a row (48) sums of the same pixels in another order."""
    import torch

    scene = _scene_with(tmp_path, "bands.usda", distractors=(OCCLUDER, DECOY))

    def run(by_bands: bool):
        env = make_env(24, "cpu", **scene, **{"sim.cpu_graph": False, "perception.blob": "nearest",
                                              "perception.blob_threads": bands})
        p = env.perception
        p.by_rows = by_bands
        g = torch.Generator().manual_seed(5)
        out = []
        for _ in range(30):
            a = (torch.rand(24, 4, generator=g) * 2 - 1) * 0.2
            a[:, 0] += env.hover_action
            obs, rew, _, _ = env.step(a)
            out.append({"color": p.color.numpy().copy(), "depth": p.depth.numpy().copy(),
                        "pixels": p.pixel_count.numpy().copy(), "count": p.blob_count.numpy().copy(),
                        "held": p.track_held.numpy().copy(), "moments": p.moments.numpy().copy(),
                        "track": p.track.numpy().copy(), "obs": obs["policy"].numpy().copy(),
                        "rew": rew.numpy().copy()})
        return out

    serial, banded = run(False), run(True)
    for a, b in zip(serial, banded, strict=True):
        for key in a:
            if bands == 1 or key in ("color", "depth", "pixels", "count", "held"):
                np.testing.assert_array_equal(b[key], a[key], err_msg=key)
            else:
                np.testing.assert_allclose(b[key], a[key], rtol=1e-5, atol=1e-5, err_msg=key)
    assert max(s["count"].max() for s in serial) >= 2  # somewhere the mask had two components
    assert (np.stack([s["pixels"] for s in serial]) > 0).mean() > 0.5


def test_several_rasteriser_threads_an_environment_draw_the_same_frame(tmp_path, monkeypatch):
    """A GPU at large counts gives each environment fewer threads than rows (`raster_threads`), each drawing every
    R-th row of the region: the frame is the one-thread frame bit for bit, the moments its sums in another order."""
    import functools

    import torch

    import newton_servo.sim.perception as perception
    from newton_servo.kernels.cues import raster_threads

    assert raster_threads(48, 4096) == 48 and raster_threads(48, 262144) == 8 and raster_threads(48, 1 << 22) == 8
    assert raster_threads(48, 65536) == 16 and raster_threads(48, 16384) == 48
    scene = _scene_with(tmp_path, "occluded.usda", distractors=(OCCLUDER,))
    original = perception.launch_rasterize_primitives

    def run(threads: int):
        monkeypatch.setattr(perception, "launch_rasterize_primitives", functools.partial(original, threads=threads))
        env = make_env(24, "cpu", **scene, **{"sim.cpu_graph": False})
        p = env.perception
        g = torch.Generator().manual_seed(4)
        out = []
        for _ in range(20):
            a = (torch.rand(24, 4, generator=g) * 2 - 1) * 0.2
            a[:, 0] += env.hover_action
            env.step(a)
            out.append((p.color.numpy().copy(), p.depth.numpy().copy(), p.pixel_count.numpy().copy(),
                        p.cue.numpy().copy()))
        return out

    one, three = run(1), run(3)
    for (c1, d1, n1, q1), (c3, d3, n3, q3) in zip(one, three, strict=True):
        np.testing.assert_array_equal(c1, c3)
        np.testing.assert_array_equal(d1, d3)
        np.testing.assert_array_equal(n1, n3)
        np.testing.assert_allclose(q1, q3, rtol=1e-5, atol=1e-6)
    assert (np.stack([s[2] for s in one]) > 0).mean() > 0.5
