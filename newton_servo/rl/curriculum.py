"""Curriculum scheduler (SPEC 5): progress p on a fixed schedule, parameters interpolated.

    q(p) = q_easy + p (q_final - q_easy)

Direct keeps p = 1. Visual moves the target placement ranges, Dynamics the action limit, the moment
scale and the smoothing, Joint both with the same p. A parameter a curriculum does not move stays at
its final value, so at p = 1 all four are the same task.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from newton_servo.config import CurriculumKind, TaskParams

VISUAL_FIELDS = ("target_max_depth_m", "target_max_lateral_m", "target_max_vertical_m")
DYNAMICS_FIELDS = ("action_limit", "moment_scale_nm", "smoothing_alpha")
MOVES: dict[str, tuple[str, ...]] = {
    "direct": (),
    "visual": VISUAL_FIELDS,
    "dynamics": DYNAMICS_FIELDS,
    "joint": VISUAL_FIELDS + DYNAMICS_FIELDS,
}


@dataclass(frozen=True)
class CurriculumConfig:
    """Which curriculum, its schedule, and the easy end of each parameter (the final end is `TaskParams`)."""

    kind: CurriculumKind = "visual"
    ramp_fraction: float = 0.6
    """p rises linearly from 0 to 1 over this fraction of the training iterations, then stays at 1."""
    easy: TaskParams = TaskParams(
        target_max_depth_m=2.0,
        target_max_lateral_m=0.20,
        target_max_vertical_m=0.10,
        action_limit=0.35,
        moment_scale_nm=0.0015,
        smoothing_alpha=0.50,
    )
    final: TaskParams = TaskParams()

    def __post_init__(self):
        if self.kind not in MOVES:
            raise ValueError(f"unknown curriculum '{self.kind}' (choose from {', '.join(MOVES)})")
        if not 0.0 < self.ramp_fraction <= 1.0:
            raise ValueError(f"curriculum.ramp_fraction must be in (0, 1], got {self.ramp_fraction}")


def progress(cfg: CurriculumConfig, iteration: int, total_iterations: int) -> float:
    """p at the start of `iteration` (0-based) of `total_iterations`; always 1 for Direct."""
    if cfg.kind == "direct":
        return 1.0
    ramp = cfg.ramp_fraction * max(total_iterations, 1)
    return min(1.0, max(0.0, iteration / ramp))


def task_params(cfg: CurriculumConfig, p: float) -> TaskParams:
    """The task parameters at progress p."""
    moved = MOVES[cfg.kind]
    values = {}
    for f in fields(TaskParams):
        easy, final = getattr(cfg.easy, f.name), getattr(cfg.final, f.name)
        values[f.name] = easy + p * (final - easy) if f.name in moved else final
    return TaskParams(**values)
