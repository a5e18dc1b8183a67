"""APG in validated attempts (issue 29, `apg.attempts_time_s`): a run on a rollout that an earlier run warmed up goes
as a fresh run would, attempts go on until one passes its validation or the budget ends, the chosen attempt's policy
is the run's, and the choice rule."""

from __future__ import annotations

import json

import numpy as np
import pytest

from newton_servo.config import apply_overrides
from newton_servo.control.agents import PolicyAgent
from newton_servo.evaluation.apg_attempts import ATTEMPT_STRIDE, choose, train_apg_attempts
from newton_servo.evaluation.jobs import agent_setup
from newton_servo.rl.apg import actor_parameters, make_rollout, train_apg
from newton_servo.rl.train_config import TrainConfig
from newton_servo.runio import RunError

TINY = {"algorithm": "apg", "env.num_envs": 4, "apg.horizon": 4, "iterations": 10**5, "save_interval": 10**6,
        "apg.time_limit_s": 0.3, "policy_selection": "best", "selection_window": 2, "apg.validation_episodes": 8,
        "env.sim.episode_length_s": 1.0}


def test_a_run_on_a_warmed_up_rollout_goes_as_a_fresh_one(tmp_path):
    """`train_apg(rollout=...)` after another run on the same rollout: the same windows' returns and the same
    policy, bit for bit, as a fresh run of that seed (the kernels and graphs were loaded by the first)."""
    cfg = apply_overrides(TrainConfig(), {"algorithm": "apg", "env.num_envs": 4, "apg.horizon": 4, "iterations": 4,
                                          "env.sim.episode_length_s": 0.2})
    fresh = train_apg(apply_overrides(cfg, {"seed": 3}), tmp_path / "fresh", quiet=True)
    rollout = make_rollout(cfg)
    rollout.warm_up(0)
    train_apg(cfg, tmp_path / "first", quiet=True, rollout=rollout)
    second = train_apg(apply_overrides(cfg, {"seed": 3}), tmp_path / "second", quiet=True, rollout=rollout)
    assert [h["window_return"] for h in second.history] == [h["window_return"] for h in fresh.history]
    assert any(h["episodes_done"] for h in fresh.history)  # the episodes were re-drawn on the way
    a = actor_parameters(PolicyAgent(tmp_path / "fresh" / "model_4.pt", "cpu").actor)
    b = actor_parameters(PolicyAgent(tmp_path / "second" / "model_4.pt", "cpu").actor)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def test_attempts_go_on_until_the_budget_and_the_best_validated_is_the_runs(tmp_path):
    """Thresholds no policy meets: attempts of fresh seeds until another would end past the budget; the run's
    policy is the attempt of the highest validation reward, and the evaluation takes the run as any. The budget
    leaves room for a second attempt after a first that compiles the validation's kernels (an empty kernel cache:
    3.0 s of 4 once in CI, so that no second one fit)."""
    budget = 10.0
    cfg = apply_overrides(TrainConfig(), {**TINY, "seed": 5, "apg.attempts_time_s": budget,
                                          "apg.validation_success": 1.0, "apg.validation_survival": 1.0})
    result = train_apg_attempts(cfg, tmp_path / "run", quiet=True)
    run = tmp_path / "run"
    record = json.loads((run / "attempts.json").read_text())
    attempts = record["attempts"]
    assert len(attempts) >= 2 and attempts == result.attempts
    assert [x["seed"] for x in attempts] == [5 + k * ATTEMPT_STRIDE for k in range(len(attempts))]
    assert not any(x["passed"] for x in attempts)
    rewards = [x["validation"]["reward"] for x in attempts]
    assert record["chosen"] == result.chosen == int(np.argmax(rewards))
    durations = np.diff([0.0] + [x["end_s"] for x in attempts])
    assert attempts[-1]["end_s"] + durations.max() > budget  # it stopped because another would not fit
    assert all(x["end_s"] + durations[: i + 1].max() <= budget for i, x in enumerate(attempts[:-1]))
    chosen = run / "attempts" / f"a{result.chosen}"
    assert (run / "model_best.pt").read_bytes() == (chosen / "model_best.pt").read_bytes()
    assert (run / "policy.onnx").read_bytes() == (chosen / "policy.onnx").read_bytes()
    assert result.env_steps == sum(x["env_steps"] for x in attempts)
    assert result.validation_env_steps == sum(x["validation"]["env_steps"] for x in attempts) > 0
    assert agent_setup(str(run), "cpu").env_cfg.obs == "full"


def test_a_passing_attempt_ends_the_run(tmp_path):
    cfg = apply_overrides(TrainConfig(), {**TINY, "apg.attempts_time_s": 60.0, "apg.validation_success": 0.0,
                                          "apg.validation_survival": 0.0})
    result = train_apg_attempts(cfg, tmp_path / "run", quiet=True)
    assert len(result.attempts) == 1 and result.attempts[0]["passed"] and result.chosen == 0
    assert result.train_wall_s < 60.0


def test_the_choice_is_the_first_that_passed_else_the_best_validation_reward():
    def attempt(k, reward, passed):
        return {"attempt": k, "passed": passed, "validation": {"reward": reward}}

    assert choose([attempt(0, 50.0, False), attempt(1, 40.0, True), attempt(2, 90.0, True)]) == 1
    assert choose([attempt(0, 50.0, False), attempt(1, 70.0, False), attempt(2, 60.0, False)]) == 1


def test_attempts_need_a_time_limit_per_attempt(tmp_path):
    cfg = apply_overrides(TrainConfig(), {**TINY, "apg.time_limit_s": 0.0, "apg.attempts_time_s": 10.0})
    with pytest.raises(RunError, match="time_limit_s"):
        train_apg_attempts(cfg, tmp_path / "run", quiet=True)
