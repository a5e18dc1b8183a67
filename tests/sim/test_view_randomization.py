"""Per-episode randomisation of what the camera sees (issue 26): focal length, target size and target hue, in both
perception paths, each checked against a scene authored with the drawn value; the hue turn against colorsys; the
draws in their ranges and replayed from the seed."""

from __future__ import annotations

import colorsys

import numpy as np
import pytest
import warp as wp

from conftest import make_env
from newton_servo.config.realism import RAY_FOCAL_LEVELS
from newton_servo.kernels.randomize import DRAWS, pack_rgb, rotate_hue

CALM = {"reset.lin_vel_range_mps": 0.0, "reset.yaw_range_rad": 0.0, "task.smoothing_alpha": 0.0}
COL = {name: k for k, name in enumerate(DRAWS)}


@wp.kernel
def _turn(rgb: wp.array[wp.vec3], offset: wp.array[wp.float32], out: wp.array[wp.vec3], packed: wp.array[wp.uint32]):
    i = wp.tid()
    out[i] = rotate_hue(rgb[i], offset[i])
    packed[i] = pack_rgb(out[i])


def test_hue_turn_matches_colorsys_and_keeps_saturation_and_value():
    rng = np.random.default_rng(0)
    rgb = rng.uniform(0, 1, (200, 3)).astype(np.float32)
    rgb[:3] = [(1, 0, 0), (0.3, 0.3, 0.3), (0, 0, 1)]  # a primary, an achromatic colour, the blue sector
    offset = rng.uniform(-180, 180, 200).astype(np.float32)
    out, packed = wp.zeros(200, dtype=wp.vec3), wp.zeros(200, dtype=wp.uint32)
    wp.launch(_turn, 200, inputs=[wp.array(rgb, dtype=wp.vec3), wp.array(offset)], outputs=[out, packed])
    want = []
    for c, o in zip(rgb.astype(np.float64), offset):
        h, s, v = colorsys.rgb_to_hsv(*c)
        want.append(colorsys.hsv_to_rgb((h + o / 360.0) % 1.0, s, v))
    np.testing.assert_allclose(out.numpy(), np.array(want), atol=2e-5)
    np.testing.assert_allclose(out.numpy()[1], rgb[1])  # grey stays grey
    p = packed.numpy()
    channels = np.stack([(p >> (8 * k)) & 255 for k in range(4)], axis=1)
    np.testing.assert_array_equal(channels[:, 3], 255)
    assert np.abs(channels[:, :3] - np.array(want) * 255.0).max() <= 0.5 + 1e-3


VIEW_RANGES = {"randomization.focal_scale": (0.8, 1.25), "randomization.target_radius_scale": (0.7, 1.4),
               "randomization.target_hue_deg": (-15.0, 15.0)}


@pytest.mark.parametrize("perception", ["rasterised", "raytraced"])
def test_view_draws_lie_in_their_ranges_and_replay_from_the_seed(perception):
    env = make_env(64, "cpu", **VIEW_RANGES, **{"perception.mode": perception})
    first = env.realism.scales.numpy().copy()
    for name, (lo, hi) in VIEW_RANGES.items():
        x = first[:, COL[name.split(".")[1]]]
        assert lo - 1e-6 <= x.min() and x.max() <= hi + 1e-6 and x.std() > 0.05 * (hi - lo)
    f = first[:, COL["focal_scale"]]
    if perception == "raytraced":  # rounded to the ray sets' focal lengths
        levels = np.linspace(0.8, 1.25, RAY_FOCAL_LEVELS)
        assert np.abs(f[:, None] - levels[None]).min(axis=1).max() < 1e-6
        np.testing.assert_array_equal(env.perception.view_level.numpy(), np.abs(f[:, None] - levels).argmin(axis=1))
    k0 = np.array(env.servo.scene.camera.intrinsics())
    k = env.perception.intrinsics.numpy()
    np.testing.assert_allclose(k[:, :2], k0[None, :2] * f[:, None], rtol=1e-6)
    np.testing.assert_allclose(k[:, 2:], np.broadcast_to(k0[2:], (64, 2)))
    np.testing.assert_allclose(env.perception.target_scale.numpy(), first[:, COL["target_radius_scale"]])
    again = make_env(64, "cpu", **VIEW_RANGES, **{"perception.mode": perception})
    np.testing.assert_array_equal(again.realism.scales.numpy(), first)
    env.reset(seed=5)
    assert not np.allclose(env.realism.scales.numpy(), first)


def _cues(env, drone, target):
    env.place(drone, target)
    return env.perception.cue.numpy().copy()


def _poses(n, seed=3):
    rng = np.random.default_rng(seed)
    drone = np.column_stack([np.zeros(n), np.zeros(n), np.full(n, 1.5)])
    target = drone + np.column_stack([rng.uniform(2, 4, n), rng.uniform(-0.5, 0.5, n), rng.uniform(-0.3, 0.3, n)])
    return drone, target


@pytest.mark.parametrize("perception", ["rasterised", "raytraced"])
@pytest.mark.parametrize("what", ["focal", "radius", "hue"])
def test_a_drawn_view_sees_what_a_scene_authored_with_it_sees(perception, what, tmp_path):
    """The default scene with a focal factor, target size factor or hue offset drawn (a point range) gives the cues
    of a scene authored with that focal length, target size or target colour, at the same poses."""
    from newton_servo.sim.scene import SceneSpec, author_scene

    base = SceneSpec()
    h, s, v = colorsys.rgb_to_hsv(*base.target_color)
    spec, draw = {
        "focal": (SceneSpec(focal_length_mm=base.focal_length_mm * 1.2), {"randomization.focal_scale": (1.2, 1.2)}),
        "radius": (SceneSpec(target_size_m=base.target_size_m * 1.3), {"randomization.target_radius_scale": (1.3, 1.3)}),
        "hue": (SceneSpec(target_color=colorsys.hsv_to_rgb(h + 12.0 / 360.0, s, v)),
                {"randomization.target_hue_deg": (12.0, 12.0)}),
    }[what]
    authored_path = author_scene(spec, tmp_path / "authored.usda")
    common = {**CALM, "perception.mode": perception}
    drawn = make_env(6, "cpu", **common, **draw)
    authored = make_env(6, "cpu", **common, **{"scene.usd_path": str(authored_path)})
    drone, target = _poses(6)
    got, want = _cues(drawn, drone, target), _cues(authored, drone, target)
    assert want[:, 3].sum() >= 4  # most targets in view
    np.testing.assert_allclose(got, want, atol=1e-4)
    if what != "hue":  # the factor changed the image (the hue, within the mask's tolerance, does not)
        plain = _cues(make_env(6, "cpu", **common), drone, target)
        column = 2 if what == "radius" else 0  # a bigger target is nearer at its surface; a longer lens moves u
        assert np.abs(plain[:, column] - want[:, column]).max() > 1e-3


@pytest.mark.parametrize("perception", ["rasterised", "raytraced"])
def test_a_hue_beyond_the_mask_tolerance_hides_the_target(perception):
    common = {**CALM, "perception.mode": perception}
    drawn = make_env(6, "cpu", **common, **{"randomization.target_hue_deg": (40.0, 40.0)})
    assert drawn.cfg.perception.hue_tolerance_deg < 40.0
    drone, target = _poses(6)
    assert _cues(make_env(6, "cpu", **common), drone, target)[:, 3].sum() >= 4
    assert _cues(drawn, drone, target)[:, 3].sum() == 0


def test_ray_traced_focal_levels_see_what_the_evaluation_focal_scale_sees():
    """A randomised focal length over a range, ray-traced: each environment sees what the evaluation's focal scale
    (SPEC 7.5) at its drawn level sees; and the evaluation's scale composes with the drawn one."""
    common = {**CALM, "perception.mode": "raytraced"}
    n = 8
    drawn = make_env(n, "cpu", **common, **{"randomization.focal_scale": (0.9, 1.3)})
    f = drawn.realism.scales.numpy()[:, COL["focal_scale"]]
    drone, target = _poses(n, seed=4)
    got = _cues(drawn, drone, target)
    assert len(np.unique(np.round(f, 5))) >= 2
    for level in np.unique(np.round(f, 5)):
        plain = make_env(n, "cpu", **common, **{"conditions.focal_scale": float(level)})
        want = _cues(plain, drone, target)
        at = np.abs(f - level) < 1e-5
        np.testing.assert_allclose(got[at], want[at], atol=1e-4)
    k0 = np.array(drawn.servo.scene.camera.intrinsics())
    from newton_servo.config import ConditionsConfig

    drawn.set_conditions(ConditionsConfig(focal_scale=1.1))
    np.testing.assert_allclose(drawn.perception.intrinsics.numpy()[:, 0], k0[0] * 1.1 * f, rtol=1e-5)


@pytest.mark.parametrize("field,bad", [("focal_scale", (0.0, 1.1)), ("target_radius_scale", (1.2, 1.1)),
                                       ("target_hue_deg", (-190.0, 0.0))])
def test_a_bad_view_range_is_refused_in_one_line(field, bad):
    from newton_servo.config import ConfigError, EnvConfig, apply_overrides, validate_env_config

    with pytest.raises(ConfigError, match=f"randomization.{field}"):
        validate_env_config(apply_overrides(EnvConfig(), {f"randomization.{field}": bad}))
