"""Per-episode logging without a host sync: decayed sums over recently finished episodes.

Each step, `compute_rewards` adds the records of the episodes that finished in it to `step_log`.
`summarise_episodes` folds them into decayed sums (time constant ~ one rsl-rl iteration) and writes
ratios of those sums: the mean over recently finished episodes of each reward term, and the metrics
(centre and depth error over visible steps, visibility, success, survival), and whether any episode has finished
yet. rsl-rl averages `extras["log"]` over an iteration's steps; our runner averages over the steps that had finished
episodes, so the values do not read low before the first episodes end.
"""

from __future__ import annotations

import warp as wp

from newton_servo.config import REWARD_TERMS
from newton_servo.kernels.params import (
    EP_CENTER_ERR_SUM,
    EP_DEPTH_ERR_SUM,
    EP_LENGTH,
    EP_DIVERGED,
    EP_REWARD,
    EP_SUCCESS_STEPS,
    EP_TIME_OUT,
    EP_VISIBLE_STEPS,
    EPISODE_FIELDS,
)

LOG_KEYS: tuple[str, ...] = tuple(f"Episode_Reward/{t}" for t in REWARD_TERMS) + (
    "Episode_Reward/total",
    "Metrics/episode_length",
    "Metrics/center_error",
    "Metrics/depth_error_m",
    "Metrics/visibility",
    "Metrics/success",
    "Metrics/survival",
    "Episode_Termination/died",
    "Episode_Termination/time_out",
    "Episode_Termination/diverged",
    "Metrics/has_episodes",
)
"""The last key is 1 when some episode has finished recently and 0 before the first one, when the other values
are undefined and read 0: a runner averages each value over the steps where it is 1 (see `newton_servo.runner.episode_means`)."""
LOG_DECAY = 0.96
"""Weight of the older episodes per step: a time constant of 25 policy steps."""


@wp.func
def ratio(a: float, b: float) -> float:
    if b > 1.0e-6:
        return a / b
    return 0.0


@wp.kernel
def summarise_episodes(step_log: wp.array[wp.float32], decay: float, log_acc: wp.array[wp.float32],
                       values: wp.array[wp.float32]):
    """Single thread: log_acc = decay log_acc + step_log; values = LOG_KEYS."""
    for f in range(EPISODE_FIELDS + 1):
        log_acc[f] = decay * log_acc[f] + step_log[f]
    n = log_acc[EPISODE_FIELDS]
    for k in range(5):
        values[k] = ratio(log_acc[k], n)
    values[5] = ratio(log_acc[EP_REWARD], n)
    values[6] = ratio(log_acc[EP_LENGTH], n)
    values[7] = ratio(log_acc[EP_CENTER_ERR_SUM], log_acc[EP_VISIBLE_STEPS])
    values[8] = ratio(log_acc[EP_DEPTH_ERR_SUM], log_acc[EP_VISIBLE_STEPS])
    values[9] = ratio(log_acc[EP_VISIBLE_STEPS], log_acc[EP_LENGTH])
    values[10] = ratio(log_acc[EP_SUCCESS_STEPS], log_acc[EP_LENGTH])
    values[11] = ratio(log_acc[EP_TIME_OUT], n)
    values[12] = ratio(n - log_acc[EP_TIME_OUT], n)
    values[13] = ratio(log_acc[EP_TIME_OUT], n)
    values[14] = ratio(log_acc[EP_DIVERGED], n)
    values[15] = wp.where(n > 1.0e-6, 1.0, 0.0)


def launch_summarise_episodes(step_log, log_acc, values) -> None:
    """Launcher of `summarise_episodes`."""
    wp.launch(summarise_episodes, dim=1, inputs=[step_log, LOG_DECAY, log_acc], outputs=[values], device=step_log.device)
