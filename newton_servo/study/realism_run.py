"""The realism study's work (`study.realism` says what it is): train the PPO runs through the study's driver, retune
the classical gains under the preset, make the evaluations, then the outputs.

Resumable and in parts as the paper's study: a finished run, tuning or evaluation is found and skipped (an
evaluation only where it was made in the environment its condition now gives, with the gains it now uses), a killed
run resumes from its checkpoint, and `stop_after_s` or SIGTERM stops starting work and says what is left.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import pathlib
import time

from newton_servo.config import DEFAULT_SCENE, EnvConfig, TaskParams, file_sha256, replace, to_dict
from newton_servo.config.presets import with_realism
from newton_servo.control.agents import PolicyAgent, load_gains, make_classical
from newton_servo.control.controllers import CONTROLLERS, ServoGains
from newton_servo.control.diff_tuning import GradConfig
from newton_servo.control.tuning import CEMConfig, tuning_task_record
from newton_servo.evaluation.gains import tune
from newton_servo.evaluation.protocol import EvalConfig, evaluate_agent
from newton_servo.evaluation.settings import shared_settings
from newton_servo.rl.selection import run_policy
from newton_servo.rl.train_config import load_run_config
from newton_servo.runio import RunError, atomic_write_json, git_revision, read_json
from newton_servo.sim.env import ServoEnv
from newton_servo.sim.scene import ensure_default_scene
from newton_servo.sim.scene_edit import scene_parameters
from newton_servo.study.driver import Left, Part, drive, stop_on_signals
from newton_servo.study.evaluations import check_eval_settings, log_eval
from newton_servo.study.jobs import VISUAL, Deadline, StudyConfig, log, run_dir, saved_seeds
from newton_servo.study.realism import (
    AGENTS,
    PRESET,
    TRAININGS,
    Condition,
    RealismConfig,
    RealismEval,
    conditions,
    eval_jobs,
    eval_path,
    gains_path,
    make_condition,
    runs_and_seed,
    sweeps_path,
    train_study,
    training_runs,
)
from newton_servo.study.record import RUN_RECORD, Timing, read_timing, run_recorded


@dataclasses.dataclass(frozen=True)
class RealismResult:
    """What a call of `run_realism` (or `report_only`) did: the work it left, or, with none left, the outputs."""

    left: Left
    tunings_left: int = 0
    answers: tuple[str, ...] = ()
    """The report's answers to its two questions, one line each."""

    @property
    def any(self) -> bool:
        return self.left.any or bool(self.tunings_left)


@functools.lru_cache(maxsize=1)
def scene_motor_tau_s() -> float:
    """The default scene's motor time constant [s] (rise and fall, which the motor-lag sweep needs equal)."""
    ensure_default_scene(DEFAULT_SCENE)
    v = scene_parameters(DEFAULT_SCENE)["vehicle"]
    if v["tau_rise_s"] != v["tau_fall_s"]:
        raise RunError(f"{DEFAULT_SCENE}: the motor-lag sweep needs equal rise and fall time constants, got "
                       f"{v['tau_rise_s']} and {v['tau_fall_s']}")
    return float(v["tau_rise_s"])


def condition(name: str) -> Condition:
    return make_condition(name, scene_motor_tau_s())


def condition_env(cfg: RealismConfig, cond: Condition) -> EnvConfig:
    """The environment of a condition: its preset on the default EnvConfig, then its changes."""
    return replace(with_realism(EnvConfig(device=cfg.device), cond.preset), **dict(cond.env_changes))


def training_parts(cfg: RealismConfig) -> list[Part]:
    return [Part(train_study(cfg, p), runs, [], label=f"Visual PPO trained {p}: ")
            for p, runs in training_runs(cfg).items()]


# ---- the retuned gains


def cem_config(cfg: RealismConfig) -> CEMConfig:
    return CEMConfig(population=cfg.tune_population, elites=max(2, cfg.tune_population // 4),
                     generations=cfg.tune_generations, episodes_per_candidate=cfg.tune_episodes)


def tuned(cfg: RealismConfig, kind: str) -> bool:
    """Whether `kind` was retuned from today's frozen gains; RunError where it was with another search budget."""
    entry = read_json(gains_path(cfg), kind)
    if not isinstance(entry, dict):
        return False
    if entry.get("cem") != dataclasses.asdict(cem_config(cfg)):
        raise RunError(f"{gains_path(cfg)}: {kind} was retuned with {entry.get('cem')}, but this study asks for "
                       f"{dataclasses.asdict(cem_config(cfg))}: use another --out, or the same --tune-* settings")
    return entry.get("start_gains") == dataclasses.asdict(load_gains(kind, cfg.gains))


def retune(cfg: RealismConfig, kind: str, quiet: bool = False) -> None:
    """CEM over `kind`'s gains on the tuning task under the preset, from the frozen gains; merged into the file."""
    start, cem = load_gains(kind, cfg.gains), cem_config(cfg)
    env_cfg = with_realism(EnvConfig(device=cfg.device), PRESET)
    log(f"retuning {kind} under the {PRESET} preset by CEM ({cem.population} x {cem.generations} generations, "
        f"{cem.episodes_per_candidate} episodes per candidate)")
    res, how = tune(kind, "cem", env_cfg, start, "frozen", cem, GradConfig(), progress=None if quiet else log)
    path = gains_path(cfg)
    data = json.loads(path.read_text()) if path.is_file() else {}
    data[kind] = {"gains": dataclasses.asdict(res["gains"]), "method": "cem", "tuned_under": PRESET, "how": how,
                  "start": f"the frozen gains ({pathlib.Path(cfg.gains).name})",
                  "start_gains": dataclasses.asdict(start),
                  "cem": dataclasses.asdict(cem), "tuning_task": tuning_task_record(),
                  "search_score": res["search_score"], "history": res["history"], "tuning_wall_s": res["wall_s"],
                  "device": cfg.device, "git": git_revision(), "date": time.strftime("%Y-%m-%d")}
    atomic_write_json(path, data)
    log(f"retuned {kind} in {res['wall_s']:.0f} s: search score {res['search_score']:.2f}")


def agent_gains(cfg: RealismConfig, job: RealismEval) -> ServoGains:
    a = job.agent
    return load_gains(a.controller, cfg.gains if a.variant == "frozen" else gains_path(cfg))


# ---- the evaluations


def _settings(env: dict, sha256: str | None) -> tuple[str, str | None]:
    return json.dumps(shared_settings(env), sort_keys=True), sha256


def eval_done(cfg: RealismConfig, job: RealismEval) -> bool:
    """On disk, made in the environment its condition gives now (settings and scene file), and for a controller
    with the gains it uses now (an evaluation of other ones is made again)."""
    path = eval_path(cfg, job)
    have = read_json(path, "config", "env")
    untuned = job.agent.variant == "retuned" and read_json(gains_path(cfg), job.agent.controller) is None
    if not isinstance(have, dict) or untuned:
        return False
    env = condition_env(cfg, condition(job.condition))
    want = _settings(json.loads(json.dumps(to_dict(env))), file_sha256(env.scene.path))
    if _settings(have, (have.get("scene") or {}).get("sha256")) != want:
        return False
    return not job.agent.classical or read_json(path, "config", "gains") == dataclasses.asdict(agent_gains(cfg, job))


def check_finished(cfg: RealismConfig) -> None:
    """Before any work: the frozen gains and every condition can be made, and whatever is on disk was made with the
    study's settings (evaluations: episodes, runs and seed; tunings: the search budget), else RunError."""
    for kind in CONTROLLERS:
        load_gains(kind, cfg.gains)
    for name in conditions(cfg):
        condition_env(cfg, condition(name))  # every condition can be made, before any work
    check_evals(cfg)
    for kind in CONTROLLERS:
        tuned(cfg, kind)


def check_evals(cfg: RealismConfig) -> None:
    """Every evaluation on disk was made with the study's episodes, runs and seed (else RunError)."""
    study = StudyConfig(seeds=cfg.seeds, episodes=cfg.episodes)
    for job in eval_jobs(cfg):
        if eval_path(cfg, job).is_file():
            check_eval_settings(study, eval_path(cfg, job), *runs_and_seed(cfg, job))


def evaluate(cfg: RealismConfig, job: RealismEval, env: ServoEnv, policies: dict,
             gains: ServoGains | None = None) -> dict:
    """One evaluation's result (as written to its file) in `env`, its condition's environment (a controller's with
    `gains`, default its `agent_gains`)."""
    cond = condition(job.condition)
    runs, seed = runs_and_seed(cfg, job)
    ecfg = EvalConfig(episodes=cfg.episodes, runs=runs, seed=seed)
    if job.agent.classical:
        gains, kind = gains or agent_gains(cfg, job), job.agent.controller
        make = lambda e: make_classical(kind, e, gains)  # noqa: E731
    else:
        key = (job.agent.variant, job.seed)
        if key not in policies:
            run = run_dir(train_study(cfg, job.agent.variant), VISUAL.run(job.seed))
            policies[key] = PolicyAgent(run_policy(run), cfg.device)
        make = lambda e, p=policies[key]: p  # noqa: E731
    res = evaluate_agent(make, condition_env(cfg, cond), ecfg, label=job.name, progress=False, env=env)
    res.update(condition=job.condition, agent=job.agent.key, realism=dataclasses.asdict(cond), git=git_revision())
    return res


def run_evaluations(cfg: RealismConfig, deadline: Deadline, quiet: bool = False) -> tuple[int, int]:
    """Every evaluation not done, condition by condition (one environment each), none started once `deadline` has
    passed: (done, left)."""
    todo = [job for job in eval_jobs(cfg) if not eval_done(cfg, job)]
    if cfg.ray is not None:
        return _run_on_cluster(cfg, todo, deadline, quiet)
    env, env_of, policies = None, None, {}
    for i, job in enumerate(todo):
        if deadline.passed():
            return i, len(todo) - i
        if env_of != job.condition:
            env, env_of = condition_batch_env(cfg, job.condition), job.condition
        res = evaluate(cfg, job, env, policies)
        atomic_write_json(eval_path(cfg, job), res)
        if not quiet:
            log_eval(i + 1, len(todo), f"{job.name} [{job.condition}]", res)
    return len(todo), 0


def condition_batch_env(cfg: RealismConfig, name: str) -> ServoEnv:
    """The environment a condition's evaluations share (one batch of the protocol's size)."""
    batch = min(cfg.episodes, EvalConfig().max_envs)
    return ServoEnv(dataclasses.replace(condition_env(cfg, condition(name)), num_envs=batch, task=TaskParams()))


def _run_on_cluster(cfg: RealismConfig, todo: list[RealismEval], deadline: Deadline, quiet: bool) -> tuple[int, int]:
    """`run_evaluations` as Ray tasks: a policy's sent its files, a controller its gains."""
    from newton_servo.study import cluster  # noqa: PLC0415 (imports Ray)

    def files(job: RealismEval) -> tuple:
        if job.agent.classical:
            return ()
        return tuple(cluster.policy_files(run_dir(train_study(cfg, job.agent.variant), VISUAL.run(job.seed))))

    remote = [cluster.RemoteEval(eval_path(cfg, job), evaluate_on_node, cfg, (job, agent_gains(cfg, job) if
                                 job.agent.classical else None), job, files(job)) for job in todo]
    done: list[RealismEval] = []

    def logged(job: RealismEval, res: dict) -> None:
        done.append(job)
        if not quiet:
            log_eval(len(done), len(todo), f"{job.name} [{job.condition}]", res)

    left = cluster.remote_evaluations(cfg.ray, cfg.device, remote, logged, deadline)
    return len(done), left


def evaluate_on_node(cfg: RealismConfig, job: RealismEval, gains: ServoGains | None) -> dict:
    """`evaluate` in a task of its own (an environment of its condition, no policies held)."""
    return evaluate(cfg, job, condition_batch_env(cfg, job.condition), {}, gains)


# ---- the study


def run_realism(cfg: RealismConfig, quiet: bool = False) -> RealismResult:
    """Train what is missing, retune, evaluate what is missing, then write the tables, figures and REPORT. With
    `cfg.stop_after_s`, or on SIGTERM, stops starting work and returns what is left; the same call again continues."""
    from newton_servo.study.realism_report import write_outputs  # noqa: PLC0415 (defers matplotlib and scipy)

    deadline = Deadline.after(cfg.stop_after_s)
    timing = Timing(cfg.out)
    check_finished(cfg)  # before any training: a mismatch is an error now, not after hours
    atomic_write_json(sweeps_path(cfg), {"sweeps": cfg.sweeps})  # what --report-only reads back
    left = drive(training_parts(cfg), cfg.stop_after_s, quiet, timing=timing)
    done = 0
    if not left.any:
        t0 = time.time()
        with stop_on_signals(deadline, set()):
            for kind in CONTROLLERS:
                if not tuned(cfg, kind) and not deadline.passed():
                    retune(cfg, kind, quiet)
            if all(tuned(cfg, kind) for kind in CONTROLLERS):
                done, _ = run_evaluations(cfg, deadline, quiet)
        timing.add_eval_part(train_study(cfg, TRAININGS[0]), time.time() - t0, done)
        timing.write()
    tunings_left = sum(not tuned(cfg, kind) for kind in CONTROLLERS)
    evals_left = sum(not eval_done(cfg, job) for job in eval_jobs(cfg))
    why = left.why if left.any else "signal" if deadline.stop.is_set() else "time"
    result = RealismResult(Left(left.train, evals_left, why), tunings_left)
    if result.any:
        log(f"stopped with {left.train} training runs, {tunings_left} tunings and {evals_left} evaluations left")
        return result
    return RealismResult(Left(0, 0, ""), 0, write_outputs(cfg, read_timing(cfg.out)))


def report_only(cfg: RealismConfig) -> RealismResult:
    """Rewrite the tables, figures and REPORT of a finished study from its files, training and evaluating nothing."""
    from newton_servo.study.realism_report import write_outputs  # noqa: PLC0415 (defers matplotlib and scipy)

    runs = sum(not run_recorded(run_dir(train_study(cfg, p), r)) for p, rs in training_runs(cfg).items() for r in rs)
    evals = sum(not eval_path(cfg, job).is_file() for job in eval_jobs(cfg))
    tunings = sum(not isinstance(read_json(gains_path(cfg), k), dict) for k in CONTROLLERS)
    if runs or evals or tunings:
        raise RunError(f"{cfg.out} is not a finished realism study ({runs} training runs, {tunings} tunings and "
                       f"{evals} evaluations missing; the report needs each run's {' and '.join(RUN_RECORD)}): run "
                       "realism_study.py without --report-only")
    check_evals(cfg)
    return RealismResult(Left(0, 0, ""), 0, write_outputs(cfg, read_timing(cfg.out)))


def saved_realism(out: str) -> RealismConfig:
    """The settings of the study in folder `out`, from its files: its runs' seeds, budget and environments, its
    evaluations' episodes and sweeps, its tunings' search budget (RunError where it has none)."""
    probe = RealismConfig(out=out, sweeps=())
    study = train_study(probe, TRAININGS[0])
    seeds = saved_seeds(study, VISUAL)
    if not seeds:
        raise RunError(f"{out} has no realism study runs ({run_dir(study, VISUAL.run(0))} is missing): nothing to "
                       "report")
    run = load_run_config(run_dir(study, VISUAL.run(0)))
    first = eval_path(probe, RealismEval(AGENTS[2], TRAININGS[0]))
    episodes = read_json(first, "config", "eval", "episodes")
    if not isinstance(episodes, int):
        raise RunError(f"{first} is missing or not an evaluation result: nothing to report")
    sweeps = read_json(sweeps_path(probe), "sweeps")
    if not isinstance(sweeps, list):
        raise RunError(f"{sweeps_path(probe)} is missing: the study's sweeps are not recorded")
    cem = read_json(gains_path(probe), CONTROLLERS[0], "cem") or {}
    return dataclasses.replace(
        probe, seeds=seeds, budget_env_steps=run.budget_env_steps, num_envs=run.env.num_envs, episodes=episodes,
        sweeps=tuple((str(k), tuple(float(x) for x in v)) for k, v in sweeps),
        tune_population=cem.get("population", probe.tune_population),
        tune_generations=cem.get("generations", probe.tune_generations),
        tune_episodes=cem.get("episodes_per_candidate", probe.tune_episodes))
