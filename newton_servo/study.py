"""The paper's study (SPEC 7) as a resumable set of jobs, then its tables, figure and report.

Jobs, each with one output whose presence marks it done (so a rerun skips it, and a kill loses at
most the job in progress; a killed training run resumes from its last checkpoint):

    train   runs/<curriculum>-<obs>-s<seed>/            Direct/Visual/Dynamics/Joint (full obs) and
                                                       Direct with no_depth/no_proprio/state_only
    eval    evals/<agent>__<condition>.json            every policy on the hard static setting; Direct
                                                       and Visual policies and both classical
                                                       controllers also under motion, noise, focal scale

A learned method's runs are its training seeds (one evaluation run of `episodes` episodes each); a
classical controller's runs are evaluation seeds (SPEC 4).
"""

from __future__ import annotations

import contextlib
import dataclasses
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

from newton_servo.config import REPO_ROOT, ConditionsConfig
from newton_servo.runio import git_revision, short_revision

CURRICULA = ("direct", "visual", "dynamics", "joint")
ABLATIONS = ("full", "no_depth", "no_proprio", "state_only")
CONDITIONS: dict[str, ConditionsConfig] = {
    "static": ConditionsConfig(),
    "lateral": ConditionsConfig(motion="lateral"),
    "helix": ConditionsConfig(motion="helix"),
    "action": ConditionsConfig(action_noise_std=0.2),
    "visual": ConditionsConfig(cue_noise_std=0.2),
    "dropout": ConditionsConfig(cue_dropout_prob=0.2),
    "focal0.8": ConditionsConfig(focal_scale=0.8),
    "focal1.2": ConditionsConfig(focal_scale=1.2),
}
SHIFT_METHODS = ("direct", "visual")
"""Learned methods evaluated beyond the static setting (SPEC 7.3-7.5)."""
FOCAL_CONDITIONS = ("focal0.8", "focal1.2")
"""The intrinsics study also evaluates Direct PPO with No Depth, as the paper's table does."""
POLICY_EVAL_SEED = 1000
CLASSICAL_EVAL_SEED = 2000
"""Evaluation seeds, apart from training's (0-4) and from the classical gains' tuning episodes (reset seeds below
100,003): an evaluation from seed s resets its run r with seed 100,003 (s + r)."""
BESIDE_TRAINING = "classical controllers, during training"
"""The label of the evaluation part that runs while the training subprocesses do."""


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    out: str = str(REPO_ROOT / "results")
    seeds: int = 5
    budget_env_steps: int = 4_000_000
    num_envs: int = 1024
    device: str = "cpu"
    episodes: int = 200
    jobs: int = 1
    """Training runs at once (several fit on one GPU; on a CPU keep 1)."""
    gpus: int = 1
    """GPUs of this host to spread the training runs over (run i on cuda:i mod gpus)."""
    stop_after_s: float | None = None
    """Start no training run or evaluation after this many seconds [s] (those running finish), so a study
    can be done in parts that each fit a time slot; None: run to the end."""


def run_name(curriculum: str, obs: str, seed: int) -> str:
    return f"{curriculum}-{obs}-s{seed}"


def training_jobs(cfg: StudyConfig) -> list[tuple[str, str, int]]:
    jobs = [(c, "full", s) for c in CURRICULA for s in range(cfg.seeds)]
    jobs += [("direct", o, s) for o in ABLATIONS[1:] for s in range(cfg.seeds)]
    return jobs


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


def check_finished_evals(cfg: StudyConfig, classical_only: bool = False) -> None:
    """Every evaluation already on disk (of the classical controllers only, with `classical_only`) was made with the
    study's episodes, runs and seed (else RunError)."""
    from newton_servo.agents import CLASSICAL  # noqa: PLC0415

    for agent, cond in eval_jobs(cfg):
        if (agent in CLASSICAL or not classical_only) and eval_path(cfg, agent, cond).is_file():
            check_eval_settings(cfg, eval_path(cfg, agent, cond), *eval_runs_and_seed(cfg, agent in CLASSICAL))


def eval_done(cfg: StudyConfig, agent: str, cond: str) -> bool:
    """On disk and made in the environment this code evaluates with (an older one, made before a default changed,
    is evaluated again, so that every method of the study meets the same physics)."""
    from newton_servo.eval_env import current_settings, saved_settings  # noqa: PLC0415

    path = eval_path(cfg, agent, cond)
    return path.is_file() and saved_settings(path) == current_settings(cfg.device)


def check_eval_settings(cfg: StudyConfig, path: pathlib.Path, want_runs: int, want_seed: int) -> None:
    """Refuse to reuse an evaluation made with another number of episodes, runs or seed than the study's."""
    from newton_servo.runio import RunError  # noqa: PLC0415

    try:
        ev = json.loads(path.read_text())["config"]["eval"]
        have = {"episodes": ev["episodes"], "runs": ev["runs"], "seed": ev["seed"]}
    except (ValueError, KeyError, TypeError):
        raise RunError(f"{path} is not an evaluation result; delete it to evaluate again") from None
    want = {"episodes": cfg.episodes, "runs": want_runs, "seed": want_seed}
    if have != want:
        raise RunError(f"{path} was evaluated with {have}, but this study asks for {want}: use another --out, or "
                       f"the same --episodes and --seeds as before")


def _log(msg: str) -> None:
    print(f"[study {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def job_device(cfg: StudyConfig, index: int) -> str:
    """The device of the index-th training run: spread over `gpus` CUDA devices, else the study's device."""
    if cfg.device.startswith("cuda") and cfg.gpus > 1:
        return f"cuda:{index % cfg.gpus}"
    return cfg.device


@dataclasses.dataclass
class Deadline:
    """When to start no more work: at `at` (time.time()), or once `stop` is set (by SIGTERM, or by a run that came
    back unfinished)."""

    at: float = float("inf")
    stop: threading.Event = dataclasses.field(default_factory=threading.Event)

    def passed(self) -> bool:
        return self.stop.is_set() or time.time() >= self.at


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


def eval_jobs(cfg: StudyConfig) -> list[tuple[str, str]]:
    """(agent, condition) pairs; agents are run names or classical controllers."""
    jobs = [(run_name(c, "full", s), "static") for c in CURRICULA for s in range(cfg.seeds)]
    jobs += [(run_name("direct", o, s), "static") for o in ABLATIONS[1:] for s in range(cfg.seeds)]
    for cond in CONDITIONS:
        if cond != "static":
            jobs += [(run_name(m, "full", s), cond) for m in SHIFT_METHODS for s in range(cfg.seeds)]
        if cond in FOCAL_CONDITIONS:
            jobs += [(run_name("direct", "no_depth", s), cond) for s in range(cfg.seeds)]
        jobs += [(k, cond) for k in ("classical2d", "classical3d")]
    return jobs


def eval_path(cfg: StudyConfig, agent: str, cond: str) -> pathlib.Path:
    return pathlib.Path(cfg.out) / "evals" / f"{agent}__{cond}.json"


def run_evaluations(cfg: StudyConfig, quiet: bool = False, deadline: Deadline | None = None,
                    classical_only: bool = False) -> tuple[float, int, int, int]:
    """Every evaluation not yet on disk or made with other environment settings (of the classical controllers only,
    with `classical_only`), none started once `deadline` has passed; one environment per observation variant is
    reused across agents. Returns (wall-clock [s], evaluations done, evaluations left, of those done how many
    replaced older ones)."""
    from newton_servo.agents import CLASSICAL, PolicyAgent, make_classical  # noqa: PLC0415
    from newton_servo.config import EnvConfig  # noqa: PLC0415
    from newton_servo.evaluate import EvalConfig, evaluate_agent  # noqa: PLC0415
    from newton_servo.runio import atomic_write_json, list_checkpoints  # noqa: PLC0415

    t0 = time.time()
    check_finished_evals(cfg, classical_only)
    mine = [(a, c) for a, c in eval_jobs(cfg) if a in CLASSICAL or not classical_only]
    todo = [(a, c) for a, c in mine if not eval_path(cfg, a, c).is_file()]
    stale = [(a, c) for a, c in mine if eval_path(cfg, a, c).is_file() and not eval_done(cfg, a, c)]
    if stale and not quiet:
        from newton_servo.eval_env import current_settings, differences, saved_settings  # noqa: PLC0415

        change = differences(saved_settings(eval_path(cfg, *stale[0])), current_settings(cfg.device))
        _log(f"{len(stale)} evaluations were made with other environment settings than this code's ({change}): "
             "evaluating them again")
    todo += stale
    envs: dict = {}
    deadline = deadline or Deadline()
    for i, (agent, cond) in enumerate(todo):
        if deadline.passed():
            return time.time() - t0, i, len(todo) - i, sum(j in stale for j in todo[:i])
        classical = agent in CLASSICAL
        obs = "full" if classical else agent.split("-")[1]
        runs, seed = eval_runs_and_seed(cfg, classical)
        ecfg = EvalConfig(episodes=cfg.episodes, runs=runs, seed=seed, conditions=CONDITIONS[cond])
        env_cfg = EnvConfig(device=cfg.device, obs=obs)
        if classical:
            make = lambda env, k=agent: make_classical(k, env)  # noqa: E731
        else:
            ckpt = list_checkpoints(pathlib.Path(cfg.out) / "runs" / agent)[0][1]
            policy = PolicyAgent(ckpt, cfg.device)
            make = lambda env, p=policy: p  # noqa: E731
        if obs not in envs:  # one environment per observation variant, reused across agents and conditions
            envs[obs] = _eval_env(env_cfg, ecfg)
        res = evaluate_agent(make, env_cfg, ecfg, label=agent, progress=False, env=envs[obs])
        res["condition"] = cond
        res["git"] = git_revision()  # the code that made it, as a training run records
        atomic_write_json(eval_path(cfg, agent, cond), res)
        if not quiet:
            m = res["metrics"]
            _log(f"eval {i + 1}/{len(todo)} {agent} [{cond}]: reward {m['reward']['mean']:.2f}, "
                 f"success {m['success']['mean']:.3f}, survival {m['survival']['mean']:.3f}")
    return time.time() - t0, len(todo), 0, len(stale)


def eval_runs_and_seed(cfg: StudyConfig, classical: bool) -> tuple[int, int]:
    """A classical controller is evaluated over `seeds` runs from seed CLASSICAL_EVAL_SEED; a policy over one
    run from POLICY_EVAL_SEED (its runs are its training seeds)."""
    return (cfg.seeds, CLASSICAL_EVAL_SEED) if classical else (1, POLICY_EVAL_SEED)


def _eval_env(env_cfg, ecfg):
    """A ServoEnv of the evaluation's batch size (evaluate_agent sets its task and conditions)."""
    from newton_servo.config import TaskParams  # noqa: PLC0415
    from newton_servo.env import ServoEnv  # noqa: PLC0415

    batch = min(ecfg.episodes, ecfg.max_envs)
    return ServoEnv(dataclasses.replace(env_cfg, num_envs=batch, task=TaskParams(), conditions=ecfg.conditions))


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
    timing = json.loads(timing_path.read_text()) if timing_path.is_file() else {}
    t0 = time.time()
    deadline = Deadline(t0 + cfg.stop_after_s if cfg.stop_after_s is not None else float("inf"))
    procs: set = set()
    # Ctrl-C too where the runs are subprocesses; one run in this process stops at once on Ctrl-C, as before
    signals = (signal.SIGTERM,) if cfg.jobs == 1 else (signal.SIGTERM, signal.SIGINT)
    check_finished_work(cfg)  # before any training: a mismatch is an error now, not after hours
    with _stop_on_signals(deadline, procs, signals):
        jobs = [j for j in training_jobs(cfg) if not run_done(out / "runs" / run_name(*j))]
        _log(f"{len(training_jobs(cfg)) - len(jobs)} of {len(training_jobs(cfg))} training runs already done; "
             f"{len(jobs)} to go ({cfg.jobs} at once, {cfg.budget_env_steps:,} env-steps each, on {cfg.device})")
        train_left = _train_all(cfg, jobs, quiet, deadline, procs, timing, timing_path) if jobs else 0
        if not train_left:  # the learned policies can be evaluated only once every run is trained
            _record_eval_part(timing, cfg, run_evaluations(cfg, quiet, deadline))
        _write_timing(timing_path, timing)
    left = {"train": train_left, "eval": sum(not eval_done(cfg, a, c) for a, c in eval_jobs(cfg)),
            "why": "signal" if deadline.stop.is_set() else "time"}
    if left["train"] or left["eval"]:
        _log(f"stopped {'on a signal' if left['why'] == 'signal' else 'at the time limit'}: {left['train']} training "
             f"runs and {left['eval']} evaluations left")
        return {"left": left}
    return write_outputs(cfg, timing)


def _train_all(cfg: StudyConfig, jobs: list, quiet: bool, deadline: Deadline, procs: set, timing: dict,
               timing_path: pathlib.Path) -> int:
    """Train `jobs`, `cfg.jobs` at once (in subprocesses when more than one, each on a free GPU slot, while this
    process evaluates the classical controllers), adding each finished run to this call's part of the timing
    record as it finishes. Returns the number of runs left (not started or not finished)."""
    t0 = time.time()
    part = {"runs": 0, "wall_s": 0.0, "per_run_s": [], "jobs": cfg.jobs, **_stamp(cfg, t0)}
    lock = threading.Lock()

    def finished(wall: float) -> None:
        with lock:
            if not part["runs"]:
                timing.setdefault("train_parts", []).append(part)
            part["runs"] += 1
            part["per_run_s"].append(wall)
            part["wall_s"] = time.time() - t0
            part["ended"] = _clock(time.time())
            _write_timing(timing_path, timing)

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
        side = side_pool.submit(run_evaluations, cfg, quiet, deadline, True)
        walls = list(pool.map(train_in_slot, jobs))
        with lock:
            _record_eval_part(timing, cfg, side.result(), BESIDE_TRAINING)
            _write_timing(timing_path, timing)
    return sum(w is None for w in walls)


@contextlib.contextmanager
def _stop_on_signals(deadline: Deadline, procs: set, signals=(signal.SIGTERM,)):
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


def _record_eval_part(timing: dict, cfg: StudyConfig, result: tuple[float, int, int, int], what: str = "") -> None:
    """Add one evaluation part (`run_evaluations`' result) to the timing record, if it evaluated anything."""
    wall_s, done, _, replaced = result
    if done:
        timing.setdefault("eval_parts", []).append(
            {"wall_s": wall_s, "evals": done, **_stamp(cfg, time.time() - wall_s), "ended": _clock(time.time()),
             **({"what": what} if what else {}), **({"replaced": replaced} if replaced else {})})


def _stamp(cfg: StudyConfig, started: float) -> dict:
    """Where, when (it started, UTC) and with what code a part of the study ran (for its timing record)."""
    from newton_servo.bench import machine_name  # noqa: PLC0415

    return {"device": cfg.device, "card": card_name(cfg.device), "machine": machine_name("cpu"),
            "started": _clock(started), "commit": short_revision()}


def _clock(t: float) -> str:
    return time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(t))


def card_name(device: str) -> str:
    """The name of the card a CUDA device is (for the timing record); the device string otherwise."""
    if device.startswith("cuda"):
        import torch  # noqa: PLC0415

        return torch.cuda.get_device_name(torch.device(device))
    return device


def _write_timing(path, timing) -> None:
    from newton_servo.runio import atomic_write_json  # noqa: PLC0415

    atomic_write_json(path, timing)
