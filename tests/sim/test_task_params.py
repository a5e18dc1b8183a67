"""The kernels' parameter bundles are filled from the config by field name, and refuse a field no source has."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
import warp as wp

from newton_servo.config import ConditionsConfig, EnvConfig, TaskParams, replace
from newton_servo.kernels.params import MOTION_CODES, TaskConsts
from newton_servo.sim.task_params import fill_struct, make_runtime_params


def test_every_field_comes_from_the_config_by_name():
    cfg = replace(EnvConfig(), **{"reward.weight_center": 7.0, "termination.max_height_m": 3.25, "sim.decimation": 3})
    consts = fill_struct(TaskConsts, cfg.sim, cfg.reset, cfg.termination, cfg.reward, cfg.perception,
                         derived={"max_thrust_n": 0.5})
    assert consts.weight_center == 7.0 and consts.max_height_m == 3.25 and consts.max_thrust_n == 0.5
    assert consts.policy_dt_s == pytest.approx(0.03) and consts.max_episode_steps == 333  # properties count
    assert consts.depth_range_m == cfg.perception.depth_range_m
    task = TaskParams(action_limit=0.5, smoothing_alpha=0.25)
    cond = ConditionsConfig(motion="helix", motion_freq_hz=0.5, cue_noise_std=0.125)
    p = make_runtime_params(task, cond, 0.02)
    assert (p.action_limit, p.smoothing_alpha, p.cue_noise_std) == (0.5, 0.25, 0.125)
    assert p.motion == MOTION_CODES["helix"] and p.motion_omega_rad_s == pytest.approx(math.pi)


@wp.struct
class _Needs:
    weight_center: float
    not_in_any_config: float


@dataclass(frozen=True)
class _Other:
    weight_center: float = 1.0


def test_a_field_left_unset_or_found_twice_is_refused():
    cfg = EnvConfig()
    with pytest.raises(TypeError, match="_Needs.not_in_any_config must come from exactly one config source"):
        fill_struct(_Needs, cfg.reward)
    with pytest.raises(TypeError, match="weight_center.*RewardConfig, _Other"):
        fill_struct(_Needs, cfg.reward, _Other(), derived={"not_in_any_config": 0.0})
    filled = fill_struct(_Needs, cfg.reward, derived={"not_in_any_config": 2.0})
    assert (filled.weight_center, filled.not_in_any_config) == (cfg.reward.weight_center, 2.0)


def test_the_environment_writes_each_change_of_its_parameters_and_a_repeat_once():
    """`set_task_params` / `set_conditions` reach the device's parameters every time they change, back and forth; the
    same parameters again (a curriculum at its end) are not copied again."""
    from newton_servo.sim.env import ServoEnv

    env = ServoEnv(EnvConfig(num_envs=2))
    writes = []
    assign = env.params.assign
    env.params.assign = lambda value: (writes.append(1), assign(value))
    a, b = TaskParams(target_max_depth_m=3.0), TaskParams(target_max_depth_m=4.5)
    for task, depth, count in ((a, 3.0, 1), (a, 3.0, 1), (b, 4.5, 2), (a, 3.0, 3), (a, 3.0, 3)):
        env.set_task_params(task)
        assert env.params.numpy()[0]["target_max_depth_m"] == pytest.approx(depth) and len(writes) == count
    env.set_conditions(ConditionsConfig(cue_noise_std=0.25))
    assert env.params.numpy()[0]["cue_noise_std"] == pytest.approx(0.25) and len(writes) == 4
