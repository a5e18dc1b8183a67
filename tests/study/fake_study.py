"""A fabricated study folder: an evaluation file for every evaluation of the study, with the seeds and runs that
either the paired design (run k of every method on episode set k) or the older one recorded, and made-up metrics,
so that the claims and the report can be checked without training or evaluating anything."""

from __future__ import annotations

import json
import pathlib
import zlib

import numpy as np

from newton_servo.study.jobs import EvalJob, StudyConfig, eval_jobs, eval_path, eval_runs_and_seed, legacy_runs_and_seed

METRICS = ("reward", "episode_length", "center_error", "depth_error", "success", "survival")


def default_value(job: EvalJob, metric: str, run: int, episode_set: int) -> float:
    """Made-up per-run value: the method, the condition and the episode set each shift it a little."""
    rng = np.random.default_rng([zlib.crc32(repr(job.method).encode()), zlib.crc32(job.condition.encode()), run,
                                 episode_set, METRICS.index(metric)])
    base = {"reward": 90.0, "episode_length": 490.0, "center_error": 0.02, "depth_error": 0.4, "success": 0.5,
            "survival": 0.95}[metric]
    return float(base * (1.0 + 0.02 * rng.standard_normal()))


def write_study(cfg: StudyConfig, value=default_value, legacy: bool = False) -> None:
    """Every evaluation file of `cfg`'s study, each per-run value `value(job, metric, run, episode_set)` (run: the
    learned seed, or the classical run), recorded with the paired design's seeds (or, with `legacy`, the older)."""
    for job in eval_jobs(cfg):
        runs, seed = (legacy_runs_and_seed if legacy else eval_runs_and_seed)(cfg, job)
        ks = range(runs) if job.method.classical else [job.seed]
        sets = [seed + r for r in range(runs)] if job.method.classical else [seed] * len(ks)
        metrics = {}
        for m in METRICS:
            vals = [value(job, m, k, s) for k, s in zip(ks, sets)]
            metrics[m] = {"mean": float(np.mean(vals)), "std": float(np.std(vals)), "runs": vals}
        path = pathlib.Path(eval_path(cfg, job))
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"config": {"eval": {"episodes": cfg.episodes, "runs": runs, "seed": seed}},
                                    "metrics": metrics}))
