"""Choosing the policy a run hands on from its own training curves: the last one, or the best one on the hard end.

With `TrainConfig.policy_selection = "best"`, every iteration on the curriculum's hard end (progress 1) scores the
policy just updated by the mean episode reward of the last `selection_window` iterations (all of them on the hard
end); whenever the score beats the run's best so far, the policy is saved as `model_best.pt` (atomic; its
`infos["newton_servo"]["selection"]` holds the iteration and the score). The run's policy (`run_policy`: what
evaluations load and `policy.onnx` exports) is then `model_best.pt`, else the newest `model_<iteration>.pt`.

Only the training curves choose (no evaluation episode is spent or seen): rl-games' `save_best_after`, on the hard
end alone, where the training task is the final one. A late drift of the policy at the hard end (success falling
while it keeps training, results/recipe/cpu_round3/) then no longer reaches the evaluated policy.
"""

from __future__ import annotations

import math
import os
import pathlib

from newton_servo.runio import list_checkpoints, load_checkpoint

BEST = "model_best.pt"
SELECTIONS = ("last", "best")
SCORE_KEY = "Episode_Reward/total"


def window_score(history: list[dict], window: int, key: str = SCORE_KEY, curriculum: bool = True) -> float | None:
    """The mean `key` of the last `window` rows of `history`, where all of them carry it and, with `curriculum`,
    are on the hard end (progress 1); None otherwise."""
    rows = history[-window:]
    if window < 1 or len(rows) < window or (curriculum and any(r.get("progress", 0.0) < 1.0 for r in rows)):
        return None
    values = [r.get(key, math.nan) for r in rows]
    if not all(math.isfinite(v) for v in values):
        return None
    return sum(values) / window


def run_policy(run_dir) -> pathlib.Path | None:
    """The checkpoint of a run's policy: `model_best.pt` where the run selected one, else its newest
    `model_<iteration>.pt` (None if it holds neither)."""
    run_dir = pathlib.Path(run_dir)
    if (run_dir / BEST).is_file():
        return run_dir / BEST
    found = list_checkpoints(run_dir)
    return found[0][1] if found else None


class BestPolicy:
    """The iteration hook (`hook(runner, iteration)`) that keeps a run's best policy on the hard end (module doc)."""

    def __init__(self, run_dir, window: int):
        self.path = pathlib.Path(run_dir) / BEST
        self.window = int(window)
        self.best_score = -math.inf
        self.best_iteration = 0

    def restore(self, iteration: int) -> None:
        """On resuming at `iteration`: the saved best, if it was chosen at or before it; one chosen later belongs
        to the discarded iterations and is removed (the resumed run chooses again)."""
        if not self.path.is_file():
            return
        chosen = load_checkpoint(self.path)["infos"]["newton_servo"].get("selection", {})
        if int(chosen.get("iteration", math.inf)) <= iteration:
            self.best_score, self.best_iteration = float(chosen["score"]), int(chosen["iteration"])
        else:
            os.remove(self.path)

    def __call__(self, runner, iteration: int) -> None:
        score = window_score(runner.history, self.window)
        if score is None or score <= self.best_score:
            return
        self.best_score, self.best_iteration = score, iteration
        runner.save(str(self.path), infos=None, selection={"iteration": iteration, "score": score,
                                                           "window": self.window, "key": SCORE_KEY})
