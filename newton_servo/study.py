"""The paper's study (SPEC 7) as a resumable set of jobs (`study_jobs`), then its tables, figure and report.

A finished job's output marks it done, so a rerun skips it and a kill loses at most the job in progress (a
killed training run resumes from its last checkpoint). This module trains the runs, several at once on a GPU
while the classical controllers are evaluated beside them, and keeps the timing record of each part.
"""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import queue
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

from newton_servo.config import REPO_ROOT
from newton_servo.runio import short_revision
from newton_servo.study_eval import check_finished_evals, eval_done, run_evaluations
from newton_servo.study_jobs import BESIDE_TRAINING, Deadline, StudyConfig, eval_jobs, run_name, training_jobs
from newton_servo.study_jobs import log as _log

__all__ = ["StudyConfig", "run_done", "run_study"]


def run_done(run_dir: pathlib.Path) -> bool:
    """Trained to its total: the exported policy and a checkpoint of the last iteration (a run stopped early
    keeps checkpoints to resume from, but exports no policy)."""
    from newton_servo.runio import RunError, list_checkpoints  # noqa: PLC0415
    from newton_servo.train import load_run_config  # noqa: PLC0415

    if not ((run_dir / "policy.onnx").is_file() and (run_dir / "curves.csv").is_file()):
        return False
    try:
        total = load_run_config(run_dir).total_iterations
    except RunError:
        return False
    ckpts = list_checkpoints(run_dir)
    return bool(ckpts) and ckpts[0][0] >= total


def check_run_settings(cfg: StudyConfig, run_dir: pathlib.Path) -> None:
    """Refuse to reuse (or go on with) a run trained with other settings than the study's: its results would
    be reported under the study's budget."""
    from newton_servo.runio import RunError  # noqa: PLC0415
    from newton_servo.train import load_run_config  # noqa: PLC0415

    if not (run_dir / "config.json").is_file():
        return
    saved = load_run_config(run_dir)
    have = {"num_envs": saved.env.num_envs, "budget": saved.budget_env_steps, "iterations": saved.iterations}
    want = {"num_envs": cfg.num_envs, "budget": cfg.budget_env_steps, "iterations": 0}
    if have != want:
        raise RunError(f"{run_dir} was trained with {have}, but this study asks for {want}: use another --out, or "
                       f"the same --budget and --num-envs as before")


def check_finished_work(cfg: StudyConfig) -> None:
    """Every run and evaluation already in `cfg.out` was made with the study's settings (else RunError)."""
    for job in training_jobs(cfg):
        check_run_settings(cfg, pathlib.Path(cfg.out) / "runs" / run_name(*job))
    check_finished_evals(cfg)


def report_only(cfg: StudyConfig) -> dict:
    """Rewrite the tables, figure and report of a finished study from its files, training and evaluating nothing (no
    GPU needed): for a study made on another machine, or after a change to the report's code."""
    from newton_servo.runio import RunError  # noqa: PLC0415
    from newton_servo.study_jobs import eval_path  # noqa: PLC0415
    from newton_servo.study_report import write_outputs  # noqa: PLC0415

    check_finished_work(cfg)
    runs = sum(not run_done(pathlib.Path(cfg.out) / "runs" / run_name(*j)) for j in training_jobs(cfg))
    evals = sum(not eval_path(cfg, a, c).is_file() for a, c in eval_jobs(cfg))
    if runs or evals:
        raise RunError(f"{cfg.out} is not a finished study ({runs} training runs and {evals} evaluations missing; the "
                       "figure needs each run's curves.csv): run reproduce.py without --report-only")
    return write_outputs(cfg, read_timing(cfg.out))


def job_device(cfg: StudyConfig, index: int) -> str:
    """The device of the index-th training run: spread over `gpus` CUDA devices, else the study's device."""
    if cfg.device.startswith("cuda") and cfg.gpus > 1:
        return f"cuda:{index % cfg.gpus}"
    return cfg.device


def train_one(cfg: StudyConfig, curriculum: str, obs: str, seed: int, quiet: bool, device: str | None = None,
              deadline: Deadline | None = None, procs: set | None = None) -> float | None:
    """Train one run to its budget; its wall-clock [s], or None where it was not started (`deadline` passed) or
    did not finish (stopped by a signal; it goes on from its checkpoint next time). Subprocesses (several
    runs at once) are kept in `procs` while they run, for the study to forward a SIGTERM to."""
    from newton_servo.cli import EXIT_PARTIAL  # noqa: PLC0415

    deadline = deadline or Deadline()
    run_dir = pathlib.Path(cfg.out) / "runs" / run_name(curriculum, obs, seed)  # its settings: check_finished_work
    if run_done(run_dir):
        return 0.0
    if deadline.passed():
        return None
    device = device or cfg.device
    tail = ["--device", device, "--run-dir", str(run_dir), "--eval-episodes", "0", "--print-every", "25"]
    if (run_dir / "config.json").is_file():  # a run stopped or killed before: go on from its last checkpoint
        args = ["--resume", *tail]
    else:
        args = ["--curriculum", curriculum, "--obs", obs, "--seed", str(seed), "--num-envs", str(cfg.num_envs),
                "--budget", str(cfg.budget_env_steps), *tail]
    t0 = time.time()
    log = run_dir.parent / f"{run_dir.name}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    if cfg.jobs == 1:  # one at a time: in this process (SIGTERM stops the run), with its output in the run's log
        from newton_servo.cli_train import main as train_main  # noqa: PLC0415

        with open(log, "a") as f, contextlib.redirect_stdout(f):
            code = train_main(args)
    else:  # several at once (on one GPU): one process each
        with open(log, "a") as f:
            proc = subprocess.Popen([sys.executable, str(REPO_ROOT / "scripts" / "train.py"), *args], stdout=f,
                                    stderr=subprocess.STDOUT, cwd=REPO_ROOT, env={**os.environ, "PYTHONUNBUFFERED": "1"},
                                    start_new_session=True)
            if procs is not None:
                procs.add(proc)
            try:
                code = proc.wait()
            finally:
                if procs is not None:
                    procs.discard(proc)
        stopped = code == EXIT_PARTIAL or (code == -signal.SIGTERM and deadline.stop.is_set())  # before its handler
        if code != 0 and not stopped:
            raise RuntimeError(f"training {run_dir.name} failed (exit {code}); see {log}")
    if not run_done(run_dir):
        deadline.stop.set()  # stopped by a signal: start nothing more
        if not quiet:
            _log(f"{run_dir.name} stopped before its end (exit {code}); the next call goes on from its checkpoint")
        return None
    wall = time.time() - t0
    if not quiet:
        _log(f"trained {run_dir.name} in {wall:.0f} s")
    return wall


def run_study(cfg: StudyConfig, quiet: bool = False) -> dict:
    """Train what is missing, evaluate what is missing, then write the tables, figure and report.

    With `cfg.stop_after_s`, stops starting work at that time and returns {"left": {...}} without the
    outputs, which need every run; the same call again continues where this one stopped. SIGTERM (and Ctrl-C
    with several runs at once) does the same at once: the runs in progress save a checkpoint and stop, and the
    next call goes on with them."""
    from newton_servo.study_report import write_outputs  # noqa: PLC0415

    out = pathlib.Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    timing_path = out / "timing.json"
    timing = read_timing(out)
    deadline = Deadline.after(cfg.stop_after_s)
    procs: set = set()
    check_finished_work(cfg)  # before any training: a mismatch is an error now, not after hours
    with stop_on_signals(deadline, procs, study_signals(cfg.jobs)):
        jobs = [j for j in training_jobs(cfg) if not run_done(out / "runs" / run_name(*j))]
        _log(f"{len(training_jobs(cfg)) - len(jobs)} of {len(training_jobs(cfg))} training runs already done; "
             f"{len(jobs)} to go ({min(cfg.jobs, len(jobs))} at once, {cfg.budget_env_steps:,} env-steps each, "
             f"on {cfg.device})")
        train_left = train_all(cfg, jobs, quiet, deadline, procs, timing, timing_path) if jobs else 0
        if not train_left:  # the learned policies can be evaluated only once every run is trained
            record_eval_part(timing, cfg, run_evaluations(cfg, quiet, deadline))
        write_timing(timing_path, timing)
    left = {"train": train_left, "eval": sum(not eval_done(cfg, a, c) for a, c in eval_jobs(cfg)),
            "why": "signal" if deadline.stop.is_set() else "time"}
    if left["train"] or left["eval"]:
        _log(f"stopped {'on a signal' if left['why'] == 'signal' else 'at the time limit'}: {left['train']} training "
             f"runs and {left['eval']} evaluations left")
        return {"left": left}
    return write_outputs(cfg, timing)


def train_all(cfg: StudyConfig, jobs: list, quiet: bool, deadline: Deadline, procs: set, timing: dict,
              timing_path: pathlib.Path, beside: bool = True) -> int:
    """Train `jobs`, `cfg.jobs` at once (in subprocesses when more than one, each on a free GPU slot, while this
    process evaluates the classical controllers, unless not `beside`), adding each finished run to this call's
    part of the timing record as it finishes. Returns the number of runs left (not started or not finished)."""
    t0 = time.time()
    part = {"runs": 0, "wall_s": 0.0, "per_run_s": [], "jobs": cfg.jobs, "budget": cfg.budget_env_steps,
            **stamp(cfg, t0)}
    lock = threading.Lock()

    def finished(wall: float) -> None:
        with lock:
            if not part["runs"]:
                timing.setdefault("train_parts", []).append(part)
            part["runs"] += 1
            part["per_run_s"].append(wall)
            part["wall_s"] = time.time() - t0
            part["ended"] = _clock(time.time())
            write_timing(timing_path, timing)

    if cfg.jobs == 1:
        walls = []
        for j in jobs:
            walls.append(train_one(cfg, *j, quiet, deadline=deadline))
            if walls[-1] is not None:
                finished(walls[-1])
        return sum(w is None for w in walls)
    slots: queue.Queue = queue.Queue()
    for i in range(cfg.jobs):
        slots.put(job_device(cfg, i))

    def train_in_slot(job) -> float | None:
        device = slots.get()
        try:
            wall = train_one(cfg, *job, quiet, device, deadline, procs)
        finally:
            slots.put(device)
        if wall is not None:
            finished(wall)
        return wall

    with ThreadPoolExecutor(max_workers=1) as side_pool, ThreadPoolExecutor(max_workers=cfg.jobs) as pool:
        side = side_pool.submit(run_evaluations, cfg, quiet, deadline, True) if beside else None
        walls = list(pool.map(train_in_slot, jobs))
        if side is not None:
            with lock:
                record_eval_part(timing, cfg, side.result(), BESIDE_TRAINING)
                write_timing(timing_path, timing)
    return sum(w is None for w in walls)


def study_signals(jobs: int) -> tuple:
    """The signals that stop a study: SIGTERM, and Ctrl-C too where the runs are subprocesses (one run in this
    process stops at once on Ctrl-C)."""
    return (signal.SIGTERM,) if jobs == 1 else (signal.SIGTERM, signal.SIGINT)


@contextlib.contextmanager
def stop_on_signals(deadline: Deadline, procs: set, signals=(signal.SIGTERM,)):
    """While the study runs, the first of `signals` starts nothing more and sends SIGTERM to the training
    subprocesses (each in its own session, so that only the study signals them: they finish the iteration, save
    and stop); a second one kills them and raises KeyboardInterrupt. Outside the main thread, a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    count = [0]

    def on_signal(signum, frame):
        count[0] += 1
        deadline.stop.set()
        for proc in list(procs):
            proc.send_signal(signal.SIGTERM) if count[0] == 1 else proc.kill()
        if count[0] > 1:
            raise KeyboardInterrupt

    previous = {s: signal.signal(s, on_signal) for s in signals}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def record_eval_part(timing: dict, cfg: StudyConfig, result: tuple[float, int, int, int], what: str = "") -> None:
    """Add one evaluation part (`run_evaluations`' result) to the timing record, if it evaluated anything."""
    wall_s, done, _, replaced = result
    if done:
        timing.setdefault("eval_parts", []).append(
            {"wall_s": wall_s, "evals": done, **stamp(cfg, time.time() - wall_s), "ended": _clock(time.time()),
             **({"what": what} if what else {}), **({"replaced": replaced} if replaced else {})})


def stamp(cfg: StudyConfig, started: float) -> dict:
    """Where, when (it started, UTC) and with what code a part of the study ran (for its timing record)."""
    from newton_servo.bench import machine_name  # noqa: PLC0415

    card = machine_name(cfg.device) if cfg.device.startswith("cuda") else cfg.device
    return {"device": cfg.device, "card": card, "machine": machine_name("cpu"),
            "started": _clock(started), "commit": short_revision()}


def _clock(t: float) -> str:
    return time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(t))


def read_timing(out) -> dict:
    """The timing record of the study (or sweep) in folder `out`; empty where there is none yet."""
    path = pathlib.Path(out) / "timing.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def write_timing(path, timing) -> None:
    from newton_servo.runio import atomic_write_json  # noqa: PLC0415

    atomic_write_json(path, timing)
