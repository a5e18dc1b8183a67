"""Target loss (issue 27) against ground truth: an occlusion hides the target for exactly its duration (both perception
paths), a jump puts it out of view at the stated angle, evasive motion keeps its speed and turn-rate limits, a moving
distractor follows its path from the target's reset position, clutter never segments as the target, the memory
observation remembers the last cue, and the re-acquisition record counts a loss and its time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import make_env
from newton_servo.config import ConditionsConfig, ConfigError, SceneConfig
from newton_servo.evaluation.protocol import run_metrics
from newton_servo.kernels.records import FIELD, MEMORY_HORIZON_S, OBSERVATION
from newton_servo.sim.distractors import make_clutter
from newton_servo.sim.scene import DistractorSpec, SceneSpec, author_scene

DT = 0.02


def hover(env, steps, record=None):
    """Step with the hover thrust and no moments; `record(env)` after each step."""
    import torch

    a = torch.zeros(env.num_envs, 4)
    a[:, 0] = env.hover_action
    out = []
    for _ in range(steps):
        env.step(a)
        if record is not None:
            out.append(record(env))
    return np.array(out)


def start_level(env, depth=2.0):
    """Every drone at rest at 1.5 m facing +x, its target `depth` ahead (the episode just begun)."""
    n = env.num_envs
    env.reset(seed=3)
    drone = np.tile([0.0, 0.0, 1.5], (n, 1))
    env.place(drone, drone + [depth, 0.0, 0.0])


@pytest.mark.parametrize("mode", ["rasterised", "raytraced"])
def test_an_occlusion_hides_the_target_for_its_duration(mode):
    cond = ConditionsConfig(occlusion_s=1.0, occlusion_time_s=(0.6, 0.6))
    env = make_env(4, "cpu", conditions=cond, **{"perception.mode": mode})
    start_level(env)
    vis = hover(env, 120, lambda e: e.perception.cue.numpy()[:, 3].copy())  # step k = row k - 1
    hidden = np.flatnonzero((vis < 0.5).any(axis=1)) + 1
    assert (vis[:, :] < 0.5).any(axis=1).sum() == 50  # 1 s of 20 ms steps
    assert hidden[0] == 30 and hidden[-1] == 79  # [start, start + duration), in every world
    assert ((vis < 0.5).all(axis=1) == (vis < 0.5).any(axis=1)).all()
    ep = env.ep_acc.numpy()
    assert (ep[:, FIELD["losses"]] == 1).all() and (ep[:, FIELD["reacquired"]] == 1).all()
    assert (ep[:, FIELD["reacquire_steps"]] == 50).all()  # back on the first step the occluder has left
    m = run_metrics(ep)
    assert m["reacquire_rate"] == 1.0 and abs(m["reacquire_time_s"] - 1.0) < 1e-6


def test_occlusion_needs_an_environment_built_with_an_occluder():
    env = make_env(2, "cpu")
    with pytest.raises(ConfigError, match="occluder"):
        env.set_conditions(ConditionsConfig(occlusion_s=0.5))


def test_a_jump_leaves_the_view_at_the_stated_angle_and_stays():
    cond = ConditionsConfig(motion="jump", jump_time_s=(0.4, 0.4), jump_angle_deg=(50.0, 80.0))
    env = make_env(16, "cpu", conditions=cond)
    start_level(env, depth=2.5)
    sv = env.servo

    def truth(e):
        q = e.states[0].body_q.numpy()
        d = q[np.arange(e.num_envs) * sv.bodies_per_world + sv.drone_body, :3]
        t = q[np.arange(e.num_envs) * sv.bodies_per_world + sv.target_body, :3]
        return np.concatenate([d, t, e.perception.cue.numpy()[:, 3:]], axis=1)

    rows = hover(env, 40, truth)
    before, after = rows[18], rows[19]  # steps 19 and 20: the jump happens at step 20
    assert (before[:, 6] == 1).all() and (after[:, 6] == 0).all()
    rel = after[:, 3:6] - after[:, 0:3]
    angle = np.degrees(np.abs(np.arctan2(rel[:, 1], rel[:, 0])))
    assert (angle > 49.5).all() and (angle < 80.5).all()
    assert len(np.unique(np.sign(rel[:, 1]))) == 2  # both sides occur
    r_before = np.hypot(*(before[:, 3:5] - before[:, 0:2]).T)
    np.testing.assert_allclose(np.hypot(rel[:, 0], rel[:, 1]), r_before, atol=0.01)  # same distance
    np.testing.assert_allclose(rows[-1][:, 3:6], after[:, 3:6], atol=1e-6)  # and it stays
    assert (env.events.jump_step.numpy()[:, 0] == 20).all()


def test_evasive_motion_keeps_its_speed_and_turn_rate_limits():
    cond = ConditionsConfig(motion="evasive", evasive_speed_mps=0.5, evasive_turn_rate_rad_s=1.0)
    env = make_env(8, "cpu", conditions=cond)
    start_level(env)
    sv = env.servo
    ids = np.arange(env.num_envs) * sv.bodies_per_world + sv.target_body
    rows = hover(env, 60, lambda e: (e.states[0].body_q.numpy()[ids, :3].copy(),
                                     e.states[0].body_qd.numpy()[ids, :3].copy()))
    pos = np.array([r[0] for r in rows])
    vel = np.array([r[1] for r in rows])
    np.testing.assert_allclose(np.linalg.norm(vel, axis=2), 0.5, rtol=1e-4)
    np.testing.assert_allclose(np.diff(pos, axis=0), vel[1:] * DT, atol=1e-5)  # it moves as it says
    cos = (vel[1:] * vel[:-1]).sum(2) / 0.25
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < math.degrees(1.0 * DT) + 1e-2
    off_axis = np.hypot(pos[:, :, 1], pos[:, :, 2] - 1.5)
    assert (off_axis[-1] > off_axis[0] + 0.4).all()  # away from the camera's axis


def _scene_with(tmp_path, *distractors):
    path = tmp_path / "scene.usda"
    author_scene(SceneSpec(distractors=tuple(distractors)), path)
    return SceneConfig(usd_path=str(path))


def test_a_moving_decoy_follows_its_path_from_the_target_reset_position(tmp_path):
    decoy = DistractorSpec(name="decoy", shape="sphere", size_m=0.2, position_m=(3.5, -0.6, 1.5),
                           color=(1.0, 0.0, 0.0), motion="lateral", motion_freq_hz=0.5, amplitude_m=0.6)
    env = make_env(4, "cpu", scene=_scene_with(tmp_path, decoy))
    assert len(env.servo.movers) == 1 and env.servo.prims.candidate.numpy().sum() == 2  # target + decoy
    env.reset(seed=1)
    anchor = env.target_anchor_w.numpy()
    body = env.servo.movers[0].body
    ids = np.arange(env.num_envs) * env.servo.bodies_per_world + body
    rows = hover(env, 30, lambda e: e.states[0].body_q.numpy()[ids, :3].copy())
    for k in (0, 12, 29):
        t = (k + 1) * DT
        want = anchor + [0.5, -0.6 + 0.6 * math.sin(2 * math.pi * 0.5 * t), 0.0]
        np.testing.assert_allclose(rows[k], want, atol=1e-5)


def test_clutter_is_drawn_but_never_segments_as_the_target(tmp_path):
    clutter = make_clutter(20, 7, (1.0, 0.0, 0.0))
    assert make_clutter(20, 7, (1.0, 0.0, 0.0)) == clutter  # reproducible from its seed
    env = make_env(4, "cpu", scene=_scene_with(tmp_path, *clutter))
    assert env.servo.prims.count >= 22 and env.servo.prims.candidate.numpy().sum() == 1
    rgb, _ = env.render_frames()
    start_level(env)
    assert (env.perception.cue.numpy()[:, 3] == 1).all()
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 3  # the clutter shows


def test_the_memory_observation_remembers_the_last_seen_cue():
    env = make_env(4, "cpu", obs="memory")
    assert env.num_obs == len(OBSERVATION) + 5
    start_level(env)
    hover(env, 3)
    seen = env.get_observations()["policy"].numpy().copy()
    assert (seen[:, 12] == 1).all() and np.allclose(seen[:, 13:16], seen[:, 9:12]) and (seen[:, 16] == 0).all()
    env.set_conditions(ConditionsConfig(cue_dropout_prob=1.0))
    hover(env, 10)
    lost = env.get_observations()["policy"].numpy()
    assert (lost[:, 9:13] == 0).all()  # no cue, not seen
    np.testing.assert_allclose(lost[:, 13:16], seen[:, 9:12], atol=0.02)  # the cue before the loss (the drone drifts)
    np.testing.assert_allclose(lost[:, 16], 10 * DT, atol=1e-5)
    hover(env, 300)
    capped = env.get_observations()["policy"].numpy()
    assert np.allclose(capped[:, 16], MEMORY_HORIZON_S) or (env.episode_length.numpy() < 250).any()
