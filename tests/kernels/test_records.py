"""The records' tables: the episode record's columns by name, and the episode log computed from them."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from newton_servo.kernels.episode_log import LOG_DECAY, launch_summarise_episodes, log_table_arrays
from newton_servo.kernels.records import EP, EPISODE_FIELD_NAMES, EPISODE_FIELDS, FIELD, LOG_KEYS, LOG_TABLE, REWARD_TERMS


def test_the_episode_record_is_laid_out_from_its_names():
    assert EPISODE_FIELD_NAMES[: len(REWARD_TERMS)] == REWARD_TERMS  # the terms first, in kernel order
    assert [FIELD[n] for n in EPISODE_FIELD_NAMES] == list(range(EPISODE_FIELDS))
    assert all(getattr(EP, n.upper()) == FIELD[n] for n in EPISODE_FIELD_NAMES)
    assert LOG_KEYS[-1] == "Metrics/has_episodes" and len(LOG_KEYS) == len(LOG_TABLE) + 1


def test_the_log_kernel_computes_the_tables_ratios(device):
    """Two episodes finish in one step: every logged value is the ratio its table row names (hand-computed)."""
    rec = np.zeros((2, EPISODE_FIELDS), dtype=np.float32)
    for r, (reward, length, visible, c_err, d_err, succ, t_out) in enumerate([(90, 500, 400, 8, 120, 300, 1),
                                                                               (10, 100, 50, 5, 30, 10, 0)]):
        rec[r, [FIELD[k] for k in ("reward", "length", "visible_steps", "center_error_sum", "depth_error_sum",
                                   "success_steps", "time_out")]] = [reward, length, visible, c_err, d_err, succ, t_out]
    rec[1, FIELD["diverged"]] = 1.0
    rec[:, : len(REWARD_TERMS)] = [[1, 2, 3, -0.5, -1], [3, 2, 1, -1.5, 0]]
    step_log = wp.array(np.append(rec.sum(axis=0), 2.0).astype(np.float32), device=device)
    acc = wp.zeros(EPISODE_FIELDS + 1, dtype=wp.float32, device=device)
    values = wp.zeros(len(LOG_KEYS), dtype=wp.float32, device=device)
    launch_summarise_episodes(step_log, log_table_arrays(device), acc, values)
    got = dict(zip(LOG_KEYS, values.numpy()))
    want = {"Episode_Reward/center": 2.0, "Episode_Reward/ang_vel": -1.0, "Episode_Reward/total": 50.0,
            "Metrics/episode_length": 300.0, "Metrics/center_error": 13 / 450, "Metrics/depth_error_m": 150 / 450,
            "Metrics/visibility": 450 / 600, "Metrics/success": 310 / 600, "Metrics/survival": 0.5,
            "Episode_Termination/died": 0.5, "Episode_Termination/time_out": 0.5,
            "Episode_Termination/diverged": 0.5, "Metrics/has_episodes": 1.0}
    assert {k: got[k] for k in want} == pytest.approx(want, rel=1e-6)
    launch_summarise_episodes(wp.zeros(EPISODE_FIELDS + 1, dtype=wp.float32, device=device), log_table_arrays(device),
                              acc, values)  # a step with no ending: the decayed sums keep the same ratios
    np.testing.assert_allclose(acc.numpy(), np.append(rec.sum(axis=0), 2.0) * LOG_DECAY, rtol=1e-6)
    assert dict(zip(LOG_KEYS, values.numpy()))["Metrics/survival"] == pytest.approx(0.5)
