"""The driver of a resumable study: train the runs that are missing, evaluate what is missing, count what is left.

The paper's study and the budget sweep are both lists of `Part`s (a study-layout folder with its runs and
evaluations) driven by `drive`. A finished run or evaluation is found and skipped; a killed run resumes from its
last checkpoint. One run at a time trains in this process; several at once each train in a worker subprocess
(`newton_servo.study.worker`, given the run's serialised TrainConfig), while this process evaluates what can be
evaluated beside them. A deadline (`--stop-after`) or a signal stops starting work; `drive` then says what is left.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

from newton_servo.config import REPO_ROOT, apply_overrides, to_dict
from newton_servo.devices import resolve_device
from newton_servo.rl.train import train_job
from newton_servo.rl.train_config import TrainConfig, load_run_config, make_train_config, resume_config, run_done
from newton_servo.runio import EXIT_PARTIAL, RunError, atomic_write_json, read_json
from newton_servo.study.evaluations import check_finished_evals, eval_done, run_evaluations
from newton_servo.study.jobs import BESIDE_TRAINING, Deadline, EvalJob, RunId, StudyConfig, log, run_dir
from newton_servo.study.record import Timing


@dataclasses.dataclass(frozen=True)
class Part:
    """A study-layout folder (`cfg.out`) with the runs to train and the evaluations to make in it."""

    cfg: StudyConfig
    runs: list[RunId]
    evals: list[EvalJob]
    label: str = ""
    """How the driver's progress lines name the part ('' for a study of one part)."""


@dataclasses.dataclass(frozen=True)
class Left:
    """The work a call left: training runs and evaluations not done, and why it stopped ('time' or 'signal')."""

    train: int
    eval: int
    why: str

    @property
    def any(self) -> bool:
        return bool(self.train or self.eval)


REALISM_GROUPS = ("vehicle", "timing", "sensors", "air", "randomization")
"""The EnvConfig groups a realism preset sets (besides its scene), compared with the study's preset."""


def check_run_settings(cfg: StudyConfig, path) -> None:
    """Refuse to reuse (or go on with) a run trained with other settings than the study's: its results would
    be reported under the study's budget."""
    if not (path / "config.json").is_file():
        return
    saved = to_dict(load_run_config(path))
    have = {"num_envs": saved["env"]["num_envs"], "budget": saved["budget_env_steps"], "iterations": saved["iterations"],
            **{key: _at(saved, key) for key, _ in cfg.overrides}}
    want = {"num_envs": cfg.num_envs, "budget": cfg.budget_env_steps, "iterations": 0,
            **{key: _at(to_dict(apply_overrides(TrainConfig(), {key: value})), key) for key, value in cfg.overrides}}
    if have != want:
        raise RunError(f"{path} was trained with {have}, but this study asks for {want}: use another --out, or "
                       f"the same --budget and --num-envs as before")
    preset = to_dict(make_train_config("cpu", cfg.num_envs, cfg.budget_env_steps, overrides=dict(cfg.overrides),
                                       realism=cfg.realism).env)
    if any(saved["env"][g] != preset[g] for g in REALISM_GROUPS):
        raise RunError(f"{path} was trained with other flight-realism settings than the '{cfg.realism}' preset this "
                       "study asks for: use another --out")


def _at(d: dict, key: str):
    for k in key.split("."):
        d = d[k]
    return d


def check_finished_work(parts: list[Part]) -> None:
    """Every run and evaluation already on disk was made with its part's settings (else RunError)."""
    for part in parts:
        for run in part.runs:
            check_run_settings(part.cfg, run_dir(part.cfg, run))
        check_finished_evals(part.cfg, part.evals)


def drive(parts: list[Part], stop_after_s: float | None = None, quiet: bool = False, timing: Timing | None = None,
          beside: list[EvalJob] | None = None) -> Left:
    """Train every part's missing runs (part by part), then, once all are trained, make the missing evaluations;
    `beside` (of the first part) are evaluated while several runs train at once. Records each part's time in
    `timing` (default: the first part's folder's). Returns the work left (none when everything is done)."""
    first = parts[0].cfg
    timing = timing or Timing(first.out)
    deadline = Deadline.after(stop_after_s)
    procs: set = set()
    check_finished_work(parts)  # before any training: a mismatch is an error now, not after hours
    if first.ray is not None:  # here, in the main thread, before the runs' threads
        from newton_servo.study.cluster import connect  # noqa: PLC0415 (imports Ray)

        connect(first.ray, first.device)
    train_left = 0
    with stop_on_signals(deadline, procs, study_signals(first.jobs if first.ray is None else 2)):
        for i, part in enumerate(parts):
            todo = [r for r in part.runs if not run_done(run_dir(part.cfg, r))]
            at_once = "as Ray tasks" if part.cfg.ray else f"{min(part.cfg.jobs, len(todo))} at once"
            log(f"{part.label}{len(part.runs) - len(todo)} of {len(part.runs)} training runs already done; "
                f"{len(todo)} to go ({at_once}, {part.cfg.budget_env_steps:,} env-steps each, on {part.cfg.device})")
            if todo:
                train_left += train_all(part.cfg, todo, quiet, deadline, procs, timing,
                                        beside=beside if i == 0 else None)
        if not train_left:  # the learned policies can be evaluated only once every run is trained
            t0, done, replaced = time.time(), 0, 0
            for part in parts:
                result = run_evaluations(part.cfg, part.evals, quiet, deadline)
                done, replaced = done + result.done, replaced + result.replaced
            timing.add_eval_part(first, time.time() - t0, done, replaced)
        timing.write()
    evals_left = sum(not eval_done(p.cfg, job) for p in parts for job in p.evals)
    left = Left(train_left, evals_left, "signal" if deadline.stop.is_set() else "time")
    if left.any:
        log(f"stopped {'on a signal' if left.why == 'signal' else 'at the time limit'}: {left.train} training "
            f"runs and {left.eval} evaluations left")
    return left


def job_device(cfg: StudyConfig, index: int) -> str:
    """The device of the index-th training slot: spread over `gpus` CUDA devices, else the study's device."""
    if cfg.device.startswith("cuda") and cfg.gpus > 1:
        return f"cuda:{index % cfg.gpus}"
    return cfg.device


def run_config(cfg: StudyConfig, run: RunId, device: str) -> tuple[TrainConfig, bool]:
    """The TrainConfig of a study's run on `device`, and whether it resumes one stopped or killed before."""
    path = run_dir(cfg, run)
    if (path / "config.json").is_file():  # its settings were checked (check_finished_work)
        return resume_config(path, device), True
    return make_train_config(resolve_device(device), cfg.num_envs, cfg.budget_env_steps, run.curriculum, run.obs,
                             seed=run.seed, overrides=dict(cfg.overrides), realism=cfg.realism), False


def train_one(cfg: StudyConfig, run: RunId, quiet: bool, device: str | None = None, deadline: Deadline | None = None,
              procs: set | None = None) -> float | None:
    """Train one run to its budget; its wall-clock [s], or None where it was not started (`deadline` passed) or
    did not finish (stopped by a signal; it goes on from its checkpoint next time). With several runs at once
    (`cfg.jobs` > 1) the run is a subprocess, kept in `procs` while it runs for the study to forward a SIGTERM to."""
    deadline = deadline or Deadline()
    path = run_dir(cfg, run)
    if run_done(path):
        return 0.0
    if deadline.passed():
        return None
    if cfg.ray is not None:
        return train_on_cluster(cfg, run, quiet, deadline, procs)
    train_cfg, resume = run_config(cfg, run, device or cfg.device)
    t0 = time.time()
    log_path = path.parent / f"{path.name}.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "a") as f:
        if cfg.jobs == 1:  # one at a time: in this process (SIGTERM stops the run), its output in the run's log
            with contextlib.redirect_stdout(f):
                code = 0 if train_job(train_cfg, path, resume=resume, print_every=25).finished else EXIT_PARTIAL
        else:
            code = _train_in_worker(train_cfg, path, resume, f, procs, worker_threads(train_cfg.env.device, cfg.jobs))
    stopped = code == EXIT_PARTIAL or (code == -signal.SIGTERM and deadline.stop.is_set())  # before its handler
    if code != 0 and not stopped:
        raise RuntimeError(f"training {path.name} failed (exit {code}); see {log_path}")
    if not run_done(path):
        deadline.stop.set()  # stopped by a signal: start nothing more
        if not quiet:
            log(f"{path.name} stopped before its end (exit {code}); the next call goes on from its checkpoint")
        return None
    wall = time.time() - t0
    if not quiet:
        log(f"trained {path.name} in {wall:.0f} s")
    return wall


def train_on_cluster(cfg: StudyConfig, run: RunId, quiet: bool, deadline: Deadline, procs: set | None) -> float | None:
    """`train_one` as a Ray task (`newton_servo.study.cluster`): a task that dies is started again from the newest
    checkpoint this process holds, at most `cfg.ray.retries` times; each attempt (node, process, first iteration,
    how it ended) is recorded in `runs/<run>.ray.json`."""
    from newton_servo.study import cluster  # noqa: PLC0415 (imports Ray)

    ray = cluster.connect(cfg.ray)
    path = run_dir(cfg, run)
    record = path.parent / f"{path.name}.ray.json"
    attempts = read_json(record, "attempts") or []
    t0 = time.time()
    for attempt in range(cfg.ray.retries + 1):
        if deadline.passed():
            return None
        train_cfg, resume = run_config(cfg, run, cfg.device)
        entry = {"started": time.strftime("%Y-%m-%d %H:%M:%S")}
        attempts.append(entry)
        path.parent.mkdir(parents=True, exist_ok=True)

        def started(msg: dict, entry=entry) -> None:
            entry.update(node=msg["node"], pid=msg["pid"], from_iteration=msg["iteration"])
            atomic_write_json(record, {"attempts": attempts})

        try:
            with open(path.parent / f"{path.name}.log", "a") as f:
                cluster.remote_train(cfg.ray, train_cfg, path, resume, f, procs, on_start=started)
            entry["outcome"] = "trained"
        except BaseException as exc:
            entry["outcome"] = type(exc).__name__
            if deadline.stop.is_set() and isinstance(exc, ray.exceptions.TaskCancelledError):
                return None  # stopped by a signal: the next call goes on from the checkpoint held here
            if not cluster.retryable(ray, exc) or attempt == cfg.ray.retries:
                raise RuntimeError(f"training {path.name} on the Ray cluster failed (attempt {attempt + 1} of "
                                   f"{cfg.ray.retries + 1}): {str(exc).splitlines()[0]}") from exc
            if not quiet:
                log(f"{path.name}: its task died ({type(exc).__name__}); starting it again from its newest "
                    f"checkpoint (retry {attempt + 1} of {cfg.ray.retries})")
            continue
        finally:
            atomic_write_json(record, {"attempts": attempts})
        if not run_done(path):
            raise RuntimeError(f"training {path.name} on the Ray cluster ended before its total; see its log")
        wall = time.time() - t0
        if not quiet:
            log(f"trained {path.name} in {wall:.0f} s on {entry.get('node', '?')}")
        return wall
    return None


def worker_threads(device: str, jobs: int) -> int | None:
    """CPU threads of each of `jobs` worker processes training on `device`: the cores shared out on a CPU (at least
    one each), None (the libraries' default) on a GPU or where OMP_NUM_THREADS is set. Without the limit every
    worker's OpenMP pool takes every core and they thrash: two 1,024-environment runs on 2 cores fell from about
    58,000 to 2,600 env-steps/s each."""
    if not device.startswith("cpu") or "OMP_NUM_THREADS" in os.environ:
        return None
    return max(1, (os.cpu_count() or 1) // max(1, jobs))


def _train_in_worker(train_cfg: TrainConfig, path, resume: bool, out, procs: set | None,
                     threads: int | None = None) -> int:
    """Train in a worker subprocess of its own session (only the study signals it), with `threads` CPU threads
    (`worker_threads`); its exit status."""
    cmd = [sys.executable, "-m", "newton_servo.study.worker", str(path)] + (["--resume"] if resume else [])
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    if threads is not None:
        env.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=out, stderr=subprocess.STDOUT, cwd=REPO_ROOT,
                            env=env, start_new_session=True, text=True)
    if procs is not None:
        procs.add(proc)
    try:
        proc.stdin.write(json.dumps(to_dict(train_cfg)))
        proc.stdin.close()
        return proc.wait()
    finally:
        if procs is not None:
            procs.discard(proc)


def train_all(cfg: StudyConfig, runs: list[RunId], quiet: bool, deadline: Deadline, procs: set, timing: Timing,
              beside: list[EvalJob] | None = None) -> int:
    """Train `runs`, `cfg.jobs` at once (in subprocesses when more than one, each on a free GPU slot, while this
    process makes the evaluations `beside`), adding each finished run to this call's part of the timing record as
    it finishes. Returns the number of runs left (not started or not finished)."""
    t0 = time.time()
    part = timing.train_part(cfg)
    if cfg.jobs == 1 and cfg.ray is None:
        walls = []
        for run in runs:
            walls.append(train_one(cfg, run, quiet, deadline=deadline))
            if walls[-1] is not None:
                timing.add_run(part, walls[-1], t0)
        return sum(w is None for w in walls)
    slots: queue.Queue = queue.Queue()
    at_once = len(runs) if cfg.ray is not None else cfg.jobs  # on a cluster, Ray places the runs
    for i in range(at_once):
        slots.put(job_device(cfg, i))

    def train_in_slot(run: RunId) -> float | None:
        device = slots.get()
        try:
            wall = train_one(cfg, run, quiet, device, deadline, procs)
        finally:
            slots.put(device)
        if wall is not None:
            timing.add_run(part, wall, t0)
        return wall

    with ThreadPoolExecutor(max_workers=1) as side_pool, ThreadPoolExecutor(max_workers=at_once) as pool:
        side = side_pool.submit(run_evaluations, cfg, beside, quiet, deadline) if beside else None
        walls = list(pool.map(train_in_slot, runs))
        if side is not None:
            result = side.result()
            timing.add_eval_part(cfg, result.wall_s, result.done, result.replaced, BESIDE_TRAINING)
            timing.write()
    return sum(w is None for w in walls)


def study_signals(jobs: int) -> tuple:
    """The signals that stop a study: SIGTERM, and Ctrl-C too where the runs are subprocesses or Ray tasks (one run
    in this process stops at once on Ctrl-C)."""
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
