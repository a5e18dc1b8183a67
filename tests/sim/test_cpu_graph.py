"""The CPU step graph (`sim.cpu_graph`, Warp's recorded launches replayed in C++) gives the launches' own results bit
for bit: observations (before and after auto-reset), rewards, dones, time-outs and episode records over a few hundred
steps with resets, for each perception path, blob rule, observation variant and the realism preset with latencies."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from newton_servo.config import ConditionsConfig, EnvConfig, replace
from newton_servo.config.presets import with_realism
from newton_servo.sim.env import ServoEnv

STEPS = 300  # 6 s at 20 ms: every setting below ends some episodes (crashes under random actions)

SETTINGS = {
    "default": {},
    "raytraced": {"perception.mode": "raytraced"},
    "nearest, occlusion, jump": {"perception.blob": "nearest", "conditions": ConditionsConfig(
        motion="jump", occlusion_s=0.5, occlusion_time_s=(0.5, 1.5), jump_time_s=(1.0, 2.0), cue_noise_std=0.02,
        cue_dropout_prob=0.05, action_noise_std=0.05)},
    "memory, evasive": {"obs": "memory", "conditions": ConditionsConfig(motion="evasive")},
    "mask image, largest": {"obs": "mask", "perception.blob": "largest"},
    "crazyflie, latencies": {"realism": "crazyflie", "timing.action_latency_steps": 2,
                             "timing.proprio_latency_steps": 1},
}


def _env(setting: dict, graph: bool, keep_final_obs: bool) -> ServoEnv:
    changes = dict(setting)
    cfg = EnvConfig(num_envs=16, seed=4)
    if changes.pop("realism", None):
        cfg = with_realism(cfg, "crazyflie")
    return ServoEnv(replace(cfg, **changes, **{"sim.cpu_graph": graph}), keep_final_obs=keep_final_obs)


@pytest.mark.parametrize("name", list(SETTINGS))
def test_the_cpu_graph_steps_as_the_launches_do(name):
    keep = name == "memory, evasive"  # the SB3 and Gymnasium adapters' final observations too
    live, graphed = _env(SETTINGS[name], False, keep), _env(SETTINGS[name], True, keep)
    assert graphed.graphed and not live.graphed
    gen = torch.Generator().manual_seed(7)
    ended = 0
    for env in (live, graphed):
        env.reset(seed=11)
    for _ in range(STEPS):
        a = torch.rand(16, 4, generator=gen) * 2.4 - 1.2
        out = [env.step(a) for env in (live, graphed)]
        for key in out[0][0].keys():
            assert torch.equal(out[0][0][key], out[1][0][key]), key
        for i in (1, 2):
            assert torch.equal(out[0][i], out[1][i])
        assert torch.equal(out[0][3]["time_outs"], out[1][3]["time_outs"])
        if keep:
            for x, y in zip(live.obs_final, graphed.obs_final):
                assert np.array_equal(x.numpy(), y.numpy())
        ended += int(out[0][2].sum())
    assert ended > 0  # resets were replayed too
    np.testing.assert_array_equal(live.ep_acc.numpy(), graphed.ep_acc.numpy())
    np.testing.assert_array_equal(live.episodes_done.numpy(), graphed.episodes_done.numpy())
    for k, v in live.episode_log.snapshot().items():
        assert torch.equal(v, graphed.episode_log.snapshot()[k]), k


def test_the_cpu_graph_follows_changes_between_steps():
    """The curriculum's parameters and the evaluation's conditions change arrays the graph reads, not the graph."""
    from newton_servo.config import TaskParams

    live, graphed = _env({}, False, False), _env({}, True, False)
    a = torch.zeros(16, 4)
    for env in (live, graphed):
        env.reset(seed=2)
        env.set_task_params(TaskParams(target_max_depth_m=3.0, target_max_lateral_m=0.5))
        env.set_conditions(ConditionsConfig(motion="helix", cue_noise_std=0.05, focal_scale=1.2))
    for _ in range(60):
        obs = [env.step(a)[0]["policy"] for env in (live, graphed)]
        assert torch.equal(obs[0], obs[1])
