"""Under torchrun the budget is the run's, shared by the ranks (not trained once by each rank)."""

from __future__ import annotations

import json

import pytest

from newton_servo.config import apply_overrides
from newton_servo.rl.train import budget_record, train
from newton_servo.rl.train_config import TrainConfig, iterations_per_rank, run_done
from newton_servo.runio import RunError


@pytest.mark.parametrize("world", [1, 2, 4])
@pytest.mark.parametrize("budget, num_envs, steps", [(4_000_000, 1024, 24), (768, 16, 8), (1_000, 16, 8), (10, 16, 8)])
def test_the_ranks_together_train_the_budget_rounded_up_to_one_iteration(world, budget, num_envs, steps):
    its = iterations_per_rank(budget, num_envs, steps, world)
    together = num_envs * steps * world  # env-steps of one iteration of all ranks
    total = its * together
    assert total >= budget and (total - budget < together or its == 1)  # rounded up, by less than one iteration
    assert its == max(1, -(-budget // together))


def test_hand_computed_split():
    # 768 env-steps at 16 envs x 8 steps: 6 iterations alone, 3 on each of 2 ranks, 2 (rounded up from 1.5) on 4
    assert [iterations_per_rank(768, 16, 8, w) for w in (1, 2, 4)] == [6, 3, 2]
    cfg = apply_overrides(TrainConfig(), {"env.num_envs": 16, "ppo.num_steps_per_env": 8, "budget_env_steps": 768})
    assert (cfg.total_iterations, cfg.rank_iterations(2), cfg.env_steps_total(2), cfg.env_steps_total(4)) == (6, 3, 768, 1024)
    assert budget_record(cfg, 2) == {"world_size": 2, "num_envs_per_rank": 16, "iterations_per_rank": 3,
                                     "env_steps_total": 768}
    fixed = apply_overrides(cfg, {"iterations": 5})  # explicit iterations are each rank's
    assert (fixed.rank_iterations(2), fixed.env_steps_total(2)) == (5, 5 * 16 * 8 * 2)


def _fake_run(path, cfg: TrainConfig, world: int, last_checkpoint: int) -> None:
    """A finished-looking run folder of `world` ranks whose last checkpoint is `last_checkpoint`."""
    from newton_servo.config import to_dict

    path.mkdir()
    (path / "config.json").write_text(json.dumps({"train": to_dict(cfg), **budget_record(cfg, world)}))
    for name in ("policy.onnx", "curves.csv", f"model_{last_checkpoint}.pt"):
        (path / name).write_bytes(b"")


def test_a_run_is_done_at_its_ranks_share_of_the_budget(tmp_path):
    cfg = apply_overrides(TrainConfig(), {"env.num_envs": 16, "ppo.num_steps_per_env": 8, "budget_env_steps": 768})
    _fake_run(tmp_path / "two", cfg, 2, 3)
    assert run_done(tmp_path / "two")  # 3 iterations of 2 ranks train the 768 env-steps
    _fake_run(tmp_path / "one", cfg, 1, 3)
    assert not run_done(tmp_path / "one")  # alone, it needs 6


def test_resuming_over_another_number_of_ranks_is_refused(tmp_path):
    cfg = apply_overrides(TrainConfig(), {"env.device": "cpu", "env.num_envs": 16, "ppo.num_steps_per_env": 8,
                                          "budget_env_steps": 768})
    _fake_run(tmp_path / "run", cfg, 2, 1)
    with pytest.raises(RunError, match="over 2 torchrun ranks"):
        train(cfg, tmp_path / "run", resume=True, quiet=True)
