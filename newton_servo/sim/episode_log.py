"""The environment's `extras["log"]`: decayed means over recently finished episodes, kept on the device.

The reward kernel adds each finished episode's record to `step_log`; `summarise` folds it into the decayed sums and
the values of `LOG_KEYS` (one kernel, no host sync). rsl-rl's logger keeps each step's `extras["log"]` dict until
its iteration ends, so every step gets its own snapshot, in preallocated slots of a ring (no allocation per step).
"""

from __future__ import annotations

import torch
import warp as wp

from newton_servo.kernels.episode_log import launch_summarise_episodes, log_table_arrays
from newton_servo.kernels.records import EPISODE_FIELDS, LOG_KEYS

LOG_RING = 256
"""Steps whose `extras["log"]` snapshots stay valid (more than any rollout length rsl-rl is run with)."""


class EpisodeLog:
    """Device buffers of the episode log and the ring of per-step snapshots."""

    keys: tuple[str, ...] = LOG_KEYS

    def __init__(self, device: str):
        self.step_log = wp.zeros(EPISODE_FIELDS + 1, dtype=wp.float32, device=device)  # finished this step, then count
        self.log_acc = wp.zeros(EPISODE_FIELDS + 1, dtype=wp.float32, device=device)  # decayed sums
        self.values = wp.zeros(len(LOG_KEYS), dtype=wp.float32, device=device)  # LOG_KEYS values
        self.table = log_table_arrays(device)
        self.tensor = wp.to_torch(self.values)  # (K,) every value, updated in place by each step
        self._ring = torch.zeros(LOG_RING, len(LOG_KEYS), device=self.tensor.device)
        self._dicts = [dict(zip(LOG_KEYS, row.unbind())) for row in self._ring]
        self._slot = 0

    def clear(self) -> None:
        """Forget every finished episode (a reset of the whole environment)."""
        self.log_acc.zero_()
        self.values.zero_()

    def summarise(self) -> None:
        """Fold this step's finished episodes into the decayed sums and the values."""
        launch_summarise_episodes(self.step_log, self.table, self.log_acc, self.values)

    def snapshot(self) -> dict[str, torch.Tensor]:
        """This step's `extras["log"]`: a copy that stays valid for the next LOG_RING - 1 steps."""
        slot = self._slot
        self._ring[slot].copy_(self.tensor)
        self._slot = (slot + 1) % LOG_RING
        return self._dicts[slot]
