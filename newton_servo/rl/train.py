"""Training job: PPO (rsl-rl) on the servo environment under a curriculum, into a run directory.

A run directory holds its own copy of the scene (`scene.usda`, which its records name relative to the folder, so
the folder evaluates and resumes wherever it is moved), `config.json` (the resolved config, the git revision, the command, the budget as trained:
torchrun ranks, environments and iterations per rank, env-steps in all), rsl-rl's
TensorBoard events plus every reward term, metric and curriculum value, `curves.csv` (one row per
iteration), the checkpoints `model_<iteration>.pt` (atomic), and at the end the policy exported as
`policy.onnx` and `policy.pt` (TorchScript).

`train` is the training itself; `train_job` wraps it as a job: progress lines, SIGTERM stopping it cleanly, the
outcome as a `TrainResult`. The main job's CLI and the study's runs both call `train_job`.

Under torchrun the budget is the run's, shared by the ranks: each trains `TrainConfig.rank_iterations(world_size)`
iterations of its own `env.num_envs` environments (`iterations_per_rank`: rounded up).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import pathlib
import signal
import sys
import threading
import time

import numpy as np
import torch

from newton_servo.config import DEFAULT_SCENE, REPO_ROOT, file_sha256, to_dict
from newton_servo.devices import dist_info
from newton_servo.rl.export import export_policy
from newton_servo.rl.resources import check_run_fits
from newton_servo.rl.runner import ServoRunner
from newton_servo.rl.selection import BEST, BestPolicy, run_policy
from newton_servo.rl.train_config import TrainConfig, load_run_config, recorded_config, run_world_size
from newton_servo.runio import RunError, atomic_write_json, git_revision, latest_good_checkpoint, read_curves, run_lock
from newton_servo.sim.env import ServoEnv
from newton_servo.sim.scene import copy_scene, ensure_default_scene


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % (2**32))


def rank_seed(seed: int, rank: int) -> int:
    """Each torchrun rank draws its own episodes: seed + 1000 rank."""
    return seed + 1000 * rank


def budget_record(cfg: TrainConfig, world_size: int) -> dict:
    """The budget as the ranks train it, for the run's config.json and checkpoints: the ranks, each one's
    environments and iterations, and the env-steps of all ranks together (the budget, rounded up to whole iterations)."""
    return {"world_size": world_size, "num_envs_per_rank": cfg.env.num_envs,
            "iterations_per_rank": cfg.rank_iterations(world_size), "env_steps_total": cfg.env_steps_total(world_size)}


def train(cfg: TrainConfig, run_dir, resume: bool = False, print_every: int = 1, quiet: bool = False,
          on_runner=None, hooks=(), save_hooks=()) -> ServoRunner:
    """Train into `run_dir` (a new one, or an existing one with `resume`) and export the final policy (only once
    trained to the end: a run stopped early by `stop_requested` has its last checkpoint, for `resume`).

    `on_runner(runner)` is called once the runner exists (to hook signals); each of `hooks` is called as
    `hook(runner, iteration)` after every iteration (a recorder, say), each of `save_hooks` as `hook(runner, path)`
    after every checkpoint saved (a study on a cluster sends it on). Returns the runner: its `history` holds one
    row per iteration and `train_wall_s` the training time.
    """
    _, rank, _ = dist_info()
    with run_lock(run_dir) if rank == 0 else contextlib.nullcontext():  # one process trains a run at a time
        return _train(cfg, pathlib.Path(run_dir), resume, print_every, quiet, on_runner, hooks, save_hooks)


def _train(cfg: TrainConfig, run_dir: pathlib.Path, resume: bool, print_every: int, quiet: bool, on_runner,
           hooks, save_hooks=()) -> ServoRunner:
    world, rank, _ = dist_info()
    if resume:  # the saved config wins: a resumed run continues the same experiment, on `cfg`'s device
        saved = load_run_config(run_dir)
        cfg = dataclasses.replace(saved, env=dataclasses.replace(saved.env, device=cfg.env.device))
        if run_world_size(run_dir) != world:  # the ranks share the budget: another number would change the run
            raise RunError(f"{run_dir} trains over {run_world_size(run_dir)} torchrun ranks; resume it over as many, "
                           f"not {world}")
    elif rank == 0 and ((run_dir / "config.json").exists() or list(run_dir.glob("model_*.pt"))):
        raise RunError(f"{run_dir} already holds a run; pass --resume to continue it or choose another --run-dir")
    check_run_fits(cfg)  # before anything is allocated or written
    if not resume and rank == 0:  # the run keeps its scene: the folder evaluates and resumes on any machine
        cfg = _keep_scene(cfg, run_dir)
    runner = make_runner(cfg, run_dir, print_every, quiet)
    if on_runner is not None:
        on_runner(runner)
    runner.iteration_hooks.extend(hooks)
    runner.save_hooks.extend(save_hooks)
    if resume:
        _restore(runner, run_dir, cfg.env.device)
    elif rank == 0:
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_json(run_dir / "config.json", {"train": to_dict(recorded_config(cfg, run_dir)), "git": git_revision(),
                                                    **budget_record(cfg, world), "command": command_line(),
                                                    "created": time.strftime("%Y-%m-%d %H:%M:%S")})
    best = _best_policy(cfg, run_dir, runner, resume, rank)
    if runner.current_learning_iteration < runner.total_iterations:
        runner.prepare_logging()  # (set-up, off the training clock)
    t0 = time.time()
    if runner.current_learning_iteration < runner.total_iterations:
        runner.learn(init_at_random_ep_len=cfg.init_at_random_ep_len)
    runner.train_wall_s = time.time() - t0
    if rank == 0 and run_finished(runner):  # a run stopped early keeps its checkpoint, to be resumed, and no policy
        export_policy(runner, run_dir, run_policy(run_dir) if best is not None else None)
    return runner


def _best_policy(cfg: TrainConfig, run_dir: pathlib.Path, runner: ServoRunner, resume: bool,
                 rank: int) -> BestPolicy | None:
    """Under `policy_selection = 'best'`, the hook that keeps the run's best policy (restored on resuming; a fresh
    run has none yet), added to the runner's iteration hooks."""
    if cfg.policy_selection != "best":
        return None
    best = BestPolicy(run_dir, cfg.selection_window)
    if rank == 0 and resume:
        best.restore(runner.current_learning_iteration)
    elif rank == 0:
        (run_dir / BEST).unlink(missing_ok=True)
    runner.iteration_hooks.append(best)
    return best


def make_runner(cfg: TrainConfig, run_dir: pathlib.Path, print_every: int, quiet: bool) -> ServoRunner:
    """The environment (with this rank's seed) and the runner over it."""
    world, rank, _ = dist_info()
    seed = rank_seed(cfg.seed, rank)
    seed_everything(seed)
    env = ServoEnv(dataclasses.replace(cfg.env, seed=seed))
    meta = {"train": to_dict(recorded_config(cfg, run_dir)), "obs": cfg.env.obs, "num_obs": env.num_obs, "num_critic_obs": env.num_critic_obs,
            **budget_record(cfg, world), "rank_seeds": [rank_seed(cfg.seed, r) for r in range(world)]}
    if env.image is not None:
        meta["image_shape"] = list(env.image.shape[1:])  # (1, H, W)
    rsl_cfg = cfg.ppo.to_rsl_rl(cfg.save_interval, image=env.image is not None)
    rsl_cfg["run_name"] = run_dir.name
    stdout = sys.stdout
    if quiet:
        sys.stdout = io.StringIO()  # rsl-rl prints its models on construction
    try:
        runner = ServoRunner(env, rsl_cfg, str(run_dir), cfg.env.device, cfg.curriculum, cfg.rank_iterations(world),
                             meta, print_every=print_every)
    finally:
        sys.stdout = stdout
    runner.graph_rollout = cfg.ppo.cuda_graph_rollout
    if cfg.ppo.entropy_anneal_fraction > 0.0:
        total = runner.total_iterations
        runner.entropy_schedule = lambda it: cfg.ppo.entropy_coef_at(it, total)
    return runner


def _keep_scene(cfg: TrainConfig, run_dir: pathlib.Path) -> TrainConfig:
    """Copy the run's scene into `run_dir` (`scene.usda`) and train from the copy, which its records name relative to
    the folder, with its hash."""
    src = cfg.env.scene.path
    if src == DEFAULT_SCENE:
        ensure_default_scene(src)
    elif not src.is_file():
        raise RunError(f"scene not found: {src}")
    copy = copy_scene(src, run_dir)
    scene = dataclasses.replace(cfg.env.scene, usd_path=str(copy.resolve()), sha256=file_sha256(copy))
    return dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, scene=scene))


def command_line() -> list[str]:
    """This process's command line as a run records it, with no machine path: a path in this checkout named from
    the repository root (the script, say), any other absolute path by its file name (a run folder or scene of this
    machine; the record keeps the scene itself by name and hash), so that the record reads the same everywhere."""
    return [_portable(arg) for arg in sys.argv]


def _portable(arg: str) -> str:
    key, eq, value = arg.partition("=") if arg.startswith("--") else ("", "", arg)
    path = pathlib.Path(value)
    if not path.is_absolute():
        return arg
    ours = path.is_relative_to(REPO_ROOT) and not {"site-packages", "dist-packages"} & set(path.parts)
    name = str(path.relative_to(REPO_ROOT)) if ours else path.name  # an installed module (pytest's) by name
    return f"{key}{eq}{name}"


def _restore(runner: ServoRunner, run_dir: pathlib.Path, device: str) -> None:
    """Load the newest checkpoint that loads, its iteration and its rows of the curves (from iteration 0 if none)."""
    found = latest_good_checkpoint(run_dir, map_location=device)
    if found is None:
        print(f"[newton-servo] no loadable checkpoint in {run_dir}; starting it from iteration 0")
        return
    path, data = found
    runner.alg.load(data, None, strict=True)
    runner.current_learning_iteration = int(data["iter"])
    runner.history = [r for r in read_curves(run_dir) if r["iteration"] <= runner.current_learning_iteration]
    print(f"[newton-servo] resuming {run_dir.name} from {path.name} (iteration {data['iter']}, "
          f"curriculum p = {runner.progress(runner.current_learning_iteration):.2f})")


def run_finished(runner) -> bool:
    """Whether the runner trained to its total (not stopped early by a signal)."""
    return runner.current_learning_iteration >= runner.total_iterations


@dataclasses.dataclass(frozen=True)
class TrainResult:
    """How a training job ended."""

    run_dir: pathlib.Path
    finished: bool
    """Trained to its total, policy exported; otherwise stopped by a signal, with a checkpoint to resume from."""
    iteration: int
    total_iterations: int
    train_wall_s: float
    rank: int
    """This process's torchrun rank (0 alone writes the run)."""
    runner: ServoRunner = dataclasses.field(repr=False, compare=False)


def train_job(cfg: TrainConfig, run_dir, resume: bool = False, print_every: int = 10, hooks=(),
              save_hooks=()) -> TrainResult:
    """`train` as a job: a line saying what it trains, SIGTERM finishing the iteration, saving and stopping (a second
    one kills), under torchrun each rank's parameter fingerprint, and a line saying how it ended."""
    run_dir = pathlib.Path(run_dir)
    world = dist_info()[0]
    ranks = f" on each of {world} ranks" if world > 1 else ""
    print(f"[newton-servo] {cfg.curriculum.kind} curriculum, obs {cfg.env.obs}, {cfg.env.num_envs} envs on "
          f"{cfg.env.device}{ranks}, {cfg.rank_iterations(world)} iterations ({cfg.env_steps_total(world):,} "
          f"env-steps{' in all' if world > 1 else ''}) -> {run_dir}", flush=True)
    with _stop_on_sigterm() as on_runner:
        runner = train(cfg, run_dir, resume=resume, print_every=print_every, quiet=True, on_runner=on_runner,
                       hooks=hooks, save_hooks=save_hooks)
    if runner.is_distributed:
        flat = torch.cat([p.detach().flatten().cpu() for p in runner.alg.get_policy().parameters()])
        print(f"[newton-servo] rank {runner.gpu_global_rank}/{runner.gpu_world_size}: env seed "
              f"{runner.env.cfg.seed}, actor parameters sha256 {hashlib.sha256(flat.numpy().tobytes()).hexdigest()[:16]}",
              flush=True)
    result = TrainResult(run_dir, run_finished(runner), runner.current_learning_iteration, runner.total_iterations,
                         runner.train_wall_s, runner.gpu_global_rank, runner)
    if result.rank == 0 and not result.finished:
        print(f"[newton-servo] stopped at iteration {result.iteration} of {result.total_iterations} after "
              f"{result.train_wall_s:.1f} s; no policy exported; continue with --resume --run-dir {run_dir}", flush=True)
    elif result.rank == 0:
        print(f"[newton-servo] trained in {result.train_wall_s:.1f} s; policy exported to {run_dir}/policy.onnx",
              flush=True)
    return result


@contextlib.contextmanager
def _stop_on_sigterm():
    """While training (in the main thread), SIGTERM asks the runner to stop after its iteration and restores the
    default handler, so a second one kills; yields the `on_runner` hook that connects the runner. The caller's
    handler comes back afterwards (the study, running one run in its own process, has its own)."""
    stop = {"runner": None, "asked": False}

    def on_signal(signum, frame):  # finish the iteration, save, stop (a second signal kills)
        signal.signal(signum, signal.SIG_DFL)
        stop["asked"] = True
        if stop["runner"] is not None:
            stop["runner"].stop_requested = True

    def on_runner(runner):  # a signal that came while the runner was being built stops it at once
        stop["runner"] = runner
        runner.stop_requested = stop["asked"]

    if threading.current_thread() is not threading.main_thread():
        yield on_runner
        return
    previous = signal.signal(signal.SIGTERM, on_signal)
    try:
        yield on_runner
    finally:
        signal.signal(signal.SIGTERM, previous)
