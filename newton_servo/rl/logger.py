"""What the runner records of each training iteration, kept apart from its loop (as rsl-rl's `Logger` is).

The episode statistics come from the environment's device-side log (`extras["log"]`, no per-step host sync),
averaged over the iteration's steps at which some episode had finished; with the losses, timings and curriculum they
make one row of the run's history (`curves.csv`), its TensorBoard scalars and, every few iterations, a progress line.
"""

from __future__ import annotations

import math
import time

import torch

CURRICULUM_FIELDS = ("target_max_depth_m", "target_max_lateral_m", "target_max_vertical_m", "action_limit",
                     "moment_scale_nm", "smoothing_alpha")
"""The task parameters logged under `Curriculum/`."""


def episode_means(keys: tuple[str, ...], sums: list[float], num_steps: int) -> dict[str, float]:
    """An iteration's episode statistics from sums over the steps that had finished episodes (the last key counts
    them): NaN (not 0) before the first episode ends, and the last key becomes the fraction of such steps."""
    n = sums[-1]
    logs = {k: (v / n if n > 0 else float("nan")) for k, v in zip(keys[:-1], sums[:-1])}
    logs[keys[-1]] = n / num_steps
    return logs


def write_scalars(writer, scalars: dict[str, float], step: int) -> None:
    """`scalars` at `step`: into a TensorBoard `SummaryWriter` as one event holding them all (the same tags and values
    as one `add_scalar` each, which costs ~8x the host time: 1.8 ms against 0.22 ms for 36 on the 2-core CPU); into
    any other writer (rsl-rl's W&B and Neptune ones) by `add_scalar`."""
    from torch.utils.tensorboard import SummaryWriter  # (imported by rsl-rl's logger once it made one)

    if isinstance(writer, SummaryWriter) and writer.file_writer is not None:
        from tensorboard.compat.proto.summary_pb2 import Summary

        values = [Summary.Value(tag=k, simple_value=float(v)) for k, v in scalars.items()]
        writer.file_writer.add_summary(Summary(value=values), step)
        return
    for k, v in scalars.items():
        writer.add_scalar(k, v, step)


class IterationLog:
    """Accumulates an iteration's episode log, then turns it into the iteration's row, scalars and progress line."""

    def __init__(self, env, writer, steps_per_env: int, steps_per_iteration: int, print_every: int, reports: bool):
        self.env, self.writer = env, writer
        self.steps_per_env, self.steps_per_iteration = steps_per_env, steps_per_iteration
        self.print_every, self.reports = max(1, int(print_every)), reports
        self.view = env.log_tensor  # every value of extras["log"] in one device tensor, updated in place
        self.has_episodes = self.view[-1:]  # 1 once some episode has finished: the other values are defined
        self.acc = torch.zeros_like(self.view)

    def begin(self) -> None:
        self.acc.zero_()

    def add_step(self) -> None:
        """After each environment step: one kernel; the last entry counts the steps with finished episodes."""
        self.acc.addcmul_(self.view, self.has_episodes)

    def row(self, it: int, p: float, times: tuple[float, float, float], loss: dict, alg) -> dict:
        """The iteration's row (`curves.csv`); FloatingPointError on a non-finite loss or (once episodes finish) log."""
        t0, t1, t2 = times
        keys = self.env.log_keys
        logs = episode_means(keys, self.acc.tolist(), self.steps_per_env)
        had_episodes = logs[keys[-1]] > 0  # before the first episode ends the values are NaN
        if any(not math.isfinite(v) for v in loss.values()) or (
                had_episodes and any(not math.isfinite(v) for v in logs.values())):
            raise FloatingPointError(f"non-finite training statistics at iteration {it}: {logs} {loss}")
        return {
            "iteration": it + 1,
            "env_steps": (it + 1) * self.steps_per_iteration,
            "progress": p,
            "steps_per_s": self.steps_per_iteration / max(t2 - t0, 1e-9),
            "collect_s": t1 - t0,
            "learn_s": t2 - t1,
            "learning_rate": alg.learning_rate,
            "action_std": float(alg.get_policy().output_std.detach().mean()),
            **{f"Loss/{k}": v for k, v in loss.items()},
            **logs,
        }

    def write(self, it: int, row: dict, loss: dict, params) -> None:
        """The row's TensorBoard scalars at step `it` (none where no episode had finished, rather than a false 0)."""
        if self.writer is not None:
            write_scalars(self.writer, self.scalars(row, loss, params), it)

    def scalars(self, row: dict, loss: dict, params) -> dict[str, float]:
        """The row's TensorBoard scalars by tag (`write`)."""
        keys = self.env.log_keys
        had_episodes = row[keys[-1]] > 0
        out = {k: row[k] for k in keys if had_episodes or k == keys[-1]}
        out.update({f"Loss/{k}": v for k, v in loss.items()})
        out.update({"Loss/learning_rate": row["learning_rate"], "Policy/mean_std": row["action_std"],
                    "Perf/total_fps": row["steps_per_s"], "Perf/collection_time": row["collect_s"],
                    "Perf/learning_time": row["learn_s"]})
        if had_episodes:
            out["Train/mean_reward"] = row["Episode_Reward/total"]
            out["Train/mean_episode_length"] = row["Metrics/episode_length"]
        out["Curriculum/progress"] = row["progress"]
        out.update({f"Curriculum/{name}": getattr(params, name) for name in CURRICULUM_FIELDS})
        return out

    def report(self, row: dict, done: int, total: int, t_start: float) -> None:
        """Every `print_every` iterations (and at the last), one progress line with the time to go."""
        it = row["iteration"]
        if not self.reports or not (done % self.print_every == 0 or it == total):
            return
        m, s = divmod(int((time.time() - t_start) / done * (total - it)), 60)
        print(
            f"it {it:>5}/{total} | {row['steps_per_s']:>9,.0f} steps/s | "
            f"reward {row.get('Episode_Reward/total', 0.0):7.2f} | len {row.get('Metrics/episode_length', 0.0):5.1f} | "
            f"success {row.get('Metrics/success', 0.0):.3f} | survival {row.get('Metrics/survival', 0.0):.2f} | "
            f"p {row['progress']:.2f} | ETA {m}:{s:02d}",
            flush=True,
        )
