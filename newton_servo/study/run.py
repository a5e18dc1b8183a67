"""The paper's study (SPEC 7) end to end: its jobs (`jobs`) through the driver, then its tables, figure and report.

A finished job's output marks it done, so a rerun skips it and a kill loses at most the job in progress (a
killed training run resumes from its last checkpoint). On a GPU several runs train at once while the classical
controllers are evaluated beside them.
"""

from __future__ import annotations

import dataclasses

from newton_servo.rl.train_config import load_run_config
from newton_servo.runio import RunError
from newton_servo.study.driver import Left, Part, check_finished_work, drive
from newton_servo.study.evaluations import saved_episodes
from newton_servo.study.jobs import (
    DIRECT,
    EvalJob,
    StudyConfig,
    eval_jobs,
    eval_path,
    run_dir,
    saved_seeds,
    training_jobs,
)
from newton_servo.study.record import RUN_RECORD, read_timing, run_recorded
from newton_servo.study.report import write_outputs


@dataclasses.dataclass(frozen=True)
class StudyResult:
    """What a call of `run_study` (or `report_only`) did: the work it left, or, with none left, the outputs."""

    left: Left
    tables: tuple[str, ...] = ()
    claims: tuple[tuple[str, str, str], ...] = ()
    """(claim, verdict, evidence) of each of the paper's claims."""


def study_part(cfg: StudyConfig) -> Part:
    return Part(cfg, training_jobs(cfg), eval_jobs(cfg))


def run_study(cfg: StudyConfig, quiet: bool = False) -> StudyResult:
    """Train what is missing, evaluate what is missing, then write the tables, figure and report.

    With `cfg.stop_after_s`, stops starting work at that time and returns the work left without the outputs,
    which need every run; the same call again continues where this one stopped. SIGTERM (and Ctrl-C with several
    runs at once) does the same at once: the runs in progress save a checkpoint and stop, and the next call goes on
    with them."""
    classical = [job for job in eval_jobs(cfg) if job.method.classical]
    left = drive([study_part(cfg)], cfg.stop_after_s, quiet, beside=classical)
    if left.any:
        return StudyResult(left)
    return _outputs(cfg)


def report_only(cfg: StudyConfig) -> StudyResult:
    """Rewrite the tables, figure and report of a finished study from its files, training and evaluating nothing (no
    GPU needed): for a study made on another machine, after a change to the report's code, or in a fresh clone,
    which has what git keeps of the study (each run's config.json and curves.csv, the evaluations, timing.json) but
    no checkpoints."""
    check_finished_work([study_part(cfg)])
    runs = sum(not run_recorded(run_dir(cfg, r)) for r in training_jobs(cfg))
    evals = sum(not eval_path(cfg, job).is_file() for job in eval_jobs(cfg))
    if runs or evals:
        raise RunError(f"{cfg.out} is not a finished study ({runs} training runs and {evals} evaluations missing; the "
                       f"report needs each run's {' and '.join(RUN_RECORD)}): run reproduce.py without --report-only")
    return _outputs(cfg)


def _outputs(cfg: StudyConfig) -> StudyResult:
    out = write_outputs(cfg, read_timing(cfg.out))
    return StudyResult(Left(0, 0, ""), tuple(out["tables"]), tuple(out["claims"]))


def saved_study(out: str) -> StudyConfig:
    """The settings of the study in folder `out`, read from its files: budget and environments of its first run,
    its number of seeds and the episodes of that run's static evaluation (RunError if it has none of these)."""
    cfg = StudyConfig(out=out)
    first = run_dir(cfg, DIRECT.run(0))
    if not (first / "config.json").is_file():
        raise RunError(f"{out} has no study runs ({first} is missing): nothing to report")
    saved = load_run_config(first)
    return dataclasses.replace(cfg, seeds=saved_seeds(cfg), budget_env_steps=saved.budget_env_steps,
                               num_envs=saved.env.num_envs, episodes=saved_episodes(cfg, EvalJob(DIRECT, "static", 0)))
