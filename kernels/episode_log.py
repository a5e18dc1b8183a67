"""Per-episode logging without a host sync: decayed sums over recently finished episodes.

Each step, `compute_rewards` adds the records of the episodes that finished in it to `step_log` (the record's
fields, then their count). `summarise_episodes` folds them into decayed sums (time constant ~ one rsl-rl iteration)
and writes the ratios of `records.LOG_TABLE`: the mean over recently finished episodes of each reward term, the
metrics (centre and depth error over visible steps, visibility, success, survival), the termination causes, and
whether any episode has finished yet. rsl-rl averages `extras["log"]` over an iteration's steps; our runner averages
over the steps that had finished episodes, so the values do not read low before the first episodes end.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from newton_servo.kernels.records import EPISODE_FIELDS, LOG_TABLE, log_column

LOG_DECAY = 0.96
"""Weight of the older episodes per step: a time constant of 25 policy steps."""


@wp.func
def ratio(a: float, b: float) -> float:
    if b > 1.0e-6:
        return a / b
    return 0.0


@wp.kernel
def summarise_episodes(step_log: wp.array[wp.float32], decay: float, numerator: wp.array[wp.int32],
                       minus: wp.array[wp.int32], denominator: wp.array[wp.int32], log_acc: wp.array[wp.float32],
                       values: wp.array[wp.float32]):
    """Single thread: log_acc = decay log_acc + step_log; value k = (acc[num_k] - acc[minus_k]) / acc[den_k] (no
    minus where it is -1), then 1 if some episode has finished (the decayed count is positive), else 0."""
    for f in range(EPISODE_FIELDS + 1):
        log_acc[f] = decay * log_acc[f] + step_log[f]
    for k in range(numerator.shape[0]):
        a = log_acc[numerator[k]]
        if minus[k] >= 0:
            a = a - log_acc[minus[k]]
        values[k] = ratio(a, log_acc[denominator[k]])
    values[numerator.shape[0]] = wp.where(log_acc[EPISODE_FIELDS] > 1.0e-6, 1.0, 0.0)


def log_table_arrays(device) -> tuple[wp.array, wp.array, wp.array]:
    """`LOG_TABLE` as the (numerator, minus, denominator) column arrays `summarise_episodes` reads (made once)."""
    cols = [[log_column(num) for _, num, _, _ in LOG_TABLE],
            [-1 if sub is None else log_column(sub) for _, _, sub, _ in LOG_TABLE],
            [log_column(den) for _, _, _, den in LOG_TABLE]]
    return tuple(wp.array(np.array(c, dtype=np.int32), dtype=wp.int32, device=device) for c in cols)


def launch_summarise_episodes(step_log, table: tuple, log_acc, values) -> None:
    """Launcher of `summarise_episodes`; `table` is `log_table_arrays`' result."""
    wp.launch(summarise_episodes, dim=1, inputs=[step_log, LOG_DECAY, *table, log_acc], outputs=[values],
              device=step_log.device)
