"""Choosing a run's policy from its training curves (`newton_servo.rl.selection`): the score, the hook, the run's
policy as evaluations and the export see it, resuming."""

from __future__ import annotations

import csv
import math

import pytest
import torch

from newton_servo.config import apply_overrides
from newton_servo.rl.selection import BEST, SCORE_KEY, BestPolicy, run_policy, window_score
from newton_servo.rl.train import train
from newton_servo.rl.train_config import TrainConfig
from newton_servo.runio import load_checkpoint


def rows(rewards, progress=1.0):
    return [{"iteration": i + 1, "progress": progress, SCORE_KEY: r} for i, r in enumerate(rewards)]


def test_window_score_is_the_mean_of_the_last_rows_on_the_hard_end():
    assert window_score(rows([1.0, 2.0, 6.0]), 2) == pytest.approx(4.0)
    assert window_score(rows([1.0]), 2) is None  # too few rows
    mixed = rows([5.0], progress=0.9) + rows([1.0])
    assert window_score(mixed, 2) is None  # one row before the hard end
    assert window_score(mixed, 1) == pytest.approx(1.0)
    assert window_score(rows([1.0, math.nan]), 2) is None  # no finished episode in a row


class FakeRunner:
    def __init__(self):
        self.history, self.saved = [], []

    def save(self, path, infos=None, selection=None):
        self.saved.append(selection)


def test_hook_saves_only_on_a_better_window():
    hook, runner = BestPolicy("/nonexistent", window=2), FakeRunner()
    for it, r in enumerate([3.0, 1.0, 5.0, 4.0, 2.0, 9.0], start=1):
        runner.history.append({"iteration": it, "progress": 1.0, SCORE_KEY: r})
        hook(runner, it)
    # windows: -, 2, 3, 4.5, 3, 5.5: new bests at iterations 2, 3, 4 and 6
    assert [s["iteration"] for s in runner.saved] == [2, 3, 4, 6]
    assert [s["score"] for s in runner.saved] == pytest.approx([2.0, 3.0, 4.5, 5.5])
    assert hook.best_iteration == 6


def tiny(**over) -> TrainConfig:
    base = {"env.num_envs": 16, "iterations": 6, "ppo.num_steps_per_env": 8, "save_interval": 3,
            "curriculum.kind": "direct", "env.sim.episode_length_s": 0.5, "policy_selection": "best",
            "selection_window": 2}
    base.update(over)
    return apply_overrides(TrainConfig(), base)


def _scores(run):
    with open(run / "curves.csv") as f:
        hist = [{k: float(v) for k, v in r.items() if v != ""} for r in csv.DictReader(f)]
    return {int(h["iteration"]): window_score(hist[:i + 1], 2) for i, h in enumerate(hist)}


def test_a_run_hands_on_its_best_window(tmp_path):
    run = tmp_path / "run"
    train(tiny(), run, quiet=True)
    assert run_policy(run) == run / BEST
    chosen = load_checkpoint(run / BEST)["infos"]["newton_servo"]["selection"]
    scores = {it: s for it, s in _scores(run).items() if s is not None}
    best_it = max(scores, key=lambda it: (scores[it], -it))  # the first of equal bests
    assert chosen["iteration"] == best_it and chosen["score"] == pytest.approx(scores[best_it])
    # the exported policy is the selected one, not the last
    actor = load_checkpoint(run / BEST)
    from newton_servo.control.agents import PolicyAgent

    agent = PolicyAgent(run / BEST, "cpu")
    obs = torch.randn(5, agent.num_obs)
    scripted = torch.jit.load(str(run / "policy.pt"))
    from tensordict import TensorDict

    torch.testing.assert_close(scripted(obs), agent.actor(TensorDict({"policy": obs}, batch_size=[5])))
    assert actor["iter"] == best_it


def test_last_selection_keeps_the_newest_checkpoint(tmp_path):
    run = tmp_path / "run"
    train(tiny(policy_selection="last"), run, quiet=True)
    assert not (run / BEST).exists()
    assert run_policy(run).name == "model_6.pt"


def test_resume_keeps_a_best_chosen_before_the_checkpoint(tmp_path):
    run = tmp_path / "run"

    def stop_after(n):
        return lambda runner: runner.iteration_hooks.append(lambda r, it: setattr(r, "stop_requested", it >= n))

    train(tiny(), run, quiet=True, on_runner=stop_after(3))
    hook = BestPolicy(run, 2)
    before = load_checkpoint(run / BEST)["infos"]["newton_servo"]["selection"] if (run / BEST).exists() else None
    hook.restore(3)
    if before is not None:
        assert hook.best_iteration == before["iteration"] and hook.best_score == pytest.approx(before["score"])
    hook.restore(1)  # a best chosen after the resumed iteration is dropped
    assert not (run / BEST).exists() or before["iteration"] <= 1
    train(tiny(), run, resume=True, quiet=True)
    assert run_policy(run) is not None


def test_bad_selection_is_refused():
    with pytest.raises(ValueError, match="policy_selection"):
        TrainConfig(policy_selection="median")
    with pytest.raises(ValueError, match="selection_window"):
        TrainConfig(selection_window=0)
