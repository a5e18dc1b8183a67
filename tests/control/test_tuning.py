"""The gains' tuning task: every gain a law uses gets a gradient there, the searches move only those gains, the
tuned gains beat their start on held-out tuning episodes, and the tuning episodes are apart from evaluation's."""

from __future__ import annotations

import json

import numpy as np
import pytest

from newton_servo.config import EnvConfig
from newton_servo.control.controllers import CONTROLLERS, DEPTH_GAINS, GAIN_NAMES, gains_used


@pytest.mark.parametrize("kind", CONTROLLERS)
def test_every_gain_the_law_uses_has_a_gradient_at_the_tuning_start(kind):
    from newton_servo.control.diff_rollout import DiffRollout, RolloutConfig
    from newton_servo.control.diff_tuning import naive_gains
    from newton_servo.control.tuning import gains_to_vector, tuning_env_config, tuning_seed

    r = DiffRollout(tuning_env_config(EnvConfig()), RolloutConfig(num_envs=8, horizon=40,
                                                                  depth_control=kind == CONTROLLERS[1]))
    r.reset(seed=tuning_seed(0, 0))
    _, grad, _ = r.gradient(gains_to_vector(naive_gains()))
    used = gains_used(kind)
    assert len(used) == (12 if kind == "classical3d" else 10)
    for name, g in zip(GAIN_NAMES, grad):
        if name in used:
            assert np.isfinite(g) and abs(g) > 1e-7, f"{name}: no gradient on the tuning task"
        else:
            assert g == 0.0, f"{name} is not in the {kind} law, yet has a gradient"


def test_cem_moves_only_the_used_gains_and_beats_its_start_on_heldout_tuning_episodes():
    from newton_servo.control.diff_tuning import NAIVE_GAIN, naive_gains
    from newton_servo.control.tuning import CEMConfig, cem_tune, heldout_score, tuning_env_config

    start = naive_gains()
    res = cem_tune("classical2d", tuning_env_config(EnvConfig()),
                   CEMConfig(population=8, elites=2, generations=3, episodes_per_candidate=8), start=start, progress=None)
    tuned = res["gains"]
    assert all(getattr(tuned, n) == pytest.approx(NAIVE_GAIN) for n in DEPTH_GAINS)  # 2D has no depth loop
    assert any(getattr(tuned, n) != pytest.approx(NAIVE_GAIN) for n in ("kp_r", "kd_r", "kp_p", "kd_p"))
    s_start, s_tuned = heldout_score("classical2d", [start, tuned], EnvConfig(), episodes=32)
    assert s_tuned > s_start + 5.0


def test_tuning_episodes_are_apart_from_training_and_evaluation_seeds():
    from newton_servo.control.tuning import TUNING_HELDOUT_SEED, TUNING_SEED_BASE, tuning_seed

    tuning = {tuning_seed(s, k) for s in range(3) for k in (*range(200), 50_000)} | {TUNING_HELDOUT_SEED}
    # the protocol's reset seeds: evaluation seed s, run r, batch k
    evaluation = {(s + r) * 100_003 + k for s in (0, 1000, 2000) for r in range(20) for k in range(4)}
    assert min(tuning) >= TUNING_SEED_BASE > max(evaluation) and max(tuning) < 2**32
    assert TUNING_HELDOUT_SEED not in {tuning_seed(s, k) for s in range(3) for k in (*range(200), 50_000)}


def test_committed_gains_record_their_tuning_task():
    """The gains the evaluations use were tuned on today's tuning task and beat their start on its held-out episodes."""
    from newton_servo.config import REPO_ROOT
    from newton_servo.control.tuning import tuning_task_record

    data = json.loads((REPO_ROOT / "configs" / "classical_gains.json").read_text())
    for kind in CONTROLLERS:
        assert data[kind]["tuning_task"] == tuning_task_record()
        assert data[kind]["tuning_task"]["reset"]["tilt_range_rad"] > 0
        assert data[kind]["heldout_tuning_reward"]["tuned"] > data[kind]["heldout_tuning_reward"]["start"]
