"""The named records the kernels write, each laid out from one table of names (pure Python, no Warp).

- The **observation** (num_envs, 12): `OBSERVATION` names its entries in the order `compute_observations` writes
  them (SPEC 3); the variants' policy columns are chosen from it by name (`newton_servo.config.POLICY_COLUMNS`).
- The **episode record** (num_envs, EPISODE_FIELDS): the weighted reward terms first (REWARD_TERMS order), then
  what the metrics need. `EP.<NAME>` is a field's column, usable inside kernels (`ep_acc[env, EP.REWARD]`);
  `FIELD[name]` the same on the host.
- The **episode log** (`extras["log"]`): `LOG_TABLE` says how each key is computed from the decayed sums of the
  finished episodes' records, as numerator (minus an optional field) over denominator; `EPISODES` names the count
  of episodes kept after the record's fields. The last key, `Metrics/has_episodes`, is 1 once an episode has
  finished (the others are undefined before and read 0).

Adding a field to a record is one line here (plus the kernel code that fills it).
"""

from __future__ import annotations

OBSERVATION: tuple[str, ...] = (
    "lin_vel_b_x", "lin_vel_b_y", "lin_vel_b_z",  # v_b [m/s]
    "ang_vel_b_x", "ang_vel_b_y", "ang_vel_b_z",  # omega_b [rad/s]
    "gravity_b_x", "gravity_b_y", "gravity_b_z",  # g_b, unit
    "u", "v", "d",  # the cue: normalised image offsets and depth
)
OBS_FULL_DIM = len(OBSERVATION)
MEMORY: tuple[str, ...] = (
    "seen",  # 1 when this step's observed cue is visible
    "last_u", "last_v", "last_d",  # the last visible observed cue (0 before the first one)
    "since_seen",  # time since that cue [s], capped at MEMORY_HORIZON_S (the cap before the first one)
)
"""The memory entries after the 12 (issue 27): the `memory` observation variant keeps all 17."""
OBS_EXT_DIM = OBS_FULL_DIM + len(MEMORY)
MEMORY_HORIZON_S = 5.0
"""`since_seen` stops growing here [s] (a policy input of order one)."""

REWARD_TERMS: tuple[str, ...] = ("center", "depth", "visible", "ang_vel", "height")
"""The reward terms (SPEC 4), in kernel order: `terms[:, k]` and the first fields of the episode record."""

EPISODE_FIELD_NAMES: tuple[str, ...] = REWARD_TERMS + (
    "reward",  # the episode's summed reward
    "length",  # policy steps
    "visible_steps",  # steps with the target visible
    "center_error_sum",  # centre error summed over the visible steps
    "depth_error_sum",  # depth error [m] summed over the visible steps
    "success_steps",  # visible, centred and at depth
    "time_out",  # 1 when the episode reached the time limit
    "diverged",  # 1 when it ended in a non-finite or blown-up state
    "locked_steps",  # visible steps whose cue lies on the true target (its ground-truth projection), not a decoy
    "losses",  # target losses (visible -> not visible) resolved: re-acquired, or not within the window
    "reacquired",  # of them, re-acquired (visible and locked again) within ConditionsConfig.reacquire_window_s
    "reacquire_steps",  # steps from loss to re-acquisition, summed over the re-acquired losses
    "lost_for",  # state, not a metric: steps since the current loss (0: not lost)
)
EPISODE_FIELDS = len(EPISODE_FIELD_NAMES)
FIELD: dict[str, int] = {name: i for i, name in enumerate(EPISODE_FIELD_NAMES)}
EP = type("EP", (), {name.upper(): i for name, i in FIELD.items()})
"""Columns of the episode record by name, as class attributes Warp kernels can read (`EP.TIME_OUT`)."""

EPISODES = "episodes"
"""The decayed number of finished episodes, kept after the record's fields in the log's accumulator."""
LOG_TABLE: tuple[tuple[str, str, str | None, str], ...] = (
    *((f"Episode_Reward/{term}", term, None, EPISODES) for term in REWARD_TERMS),
    ("Episode_Reward/total", "reward", None, EPISODES),
    ("Metrics/episode_length", "length", None, EPISODES),
    ("Metrics/center_error", "center_error_sum", None, "visible_steps"),
    ("Metrics/depth_error_m", "depth_error_sum", None, "visible_steps"),
    ("Metrics/visibility", "visible_steps", None, "length"),
    ("Metrics/success", "success_steps", None, "length"),
    ("Metrics/survival", "time_out", None, EPISODES),
    ("Episode_Termination/died", EPISODES, "time_out", EPISODES),
    ("Episode_Termination/time_out", "time_out", None, EPISODES),
    ("Episode_Termination/diverged", "diverged", None, EPISODES),
)
"""(key, numerator, subtracted from the numerator or None, denominator) of each logged mean over recent episodes."""
LOG_KEYS: tuple[str, ...] = tuple(row[0] for row in LOG_TABLE) + ("Metrics/has_episodes",)
"""The names of `extras["log"]`; the last is 1 when some episode has finished recently (a runner averages the others
over the steps where it is 1, see `newton_servo.rl.logger.episode_means`)."""


def log_column(name: str) -> int:
    """The accumulator column of a record field or of `EPISODES`."""
    return EPISODE_FIELDS if name == EPISODES else FIELD[name]
