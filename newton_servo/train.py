"""Training job: PPO (rsl-rl) on the servo environment under a curriculum, into a run directory.

A run directory holds `config.json` (the resolved config, the git revision, the command), rsl-rl's
TensorBoard events plus every reward term, metric and curriculum value, `curves.csv` (one row per
iteration), the checkpoints `model_<iteration>.pt` (atomic), and at the end the policy exported as
`policy.onnx` and `policy.pt` (TorchScript).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import pathlib
import sys
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from newton_servo.config import REPO_ROOT, ConfigError, EnvConfig, from_dict, to_dict
from newton_servo.curriculum import CurriculumConfig
from newton_servo.runio import (
    RunError, atomic_export, atomic_write_json, git_revision, latest_good_checkpoint, read_curves, run_lock,
)


@dataclass(frozen=True)
class PPOConfig:
    """PPO settings, as IsaacLab's quadcopter task (SPEC 5); the same for every curriculum."""

    num_steps_per_env: int = 24
    actor_hidden_dims: tuple[int, ...] = (64, 64)
    critic_hidden_dims: tuple[int, ...] = (64, 64)
    activation: str = "elu"
    init_noise_std: float = 1.0
    learning_rate: float = 5e-4
    schedule: str = "adaptive"
    desired_kl: float = 0.01
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    gamma: float = 0.99
    lam: float = 0.95
    clip_param: float = 0.2
    entropy_coef: float = 0.0
    value_loss_coef: float = 1.0
    max_grad_norm: float = 1.0
    obs_normalization: bool = False
    cuda_graph_update: bool = True
    """On one GPU, replay the whole PPO update as a CUDA graph (`GraphedPPO`; same mathematics as rsl-rl's)."""

    def to_rsl_rl(self, save_interval: int) -> dict:
        """rsl-rl 5.5's train config, built from a copy (rsl-rl edits the dict it gets)."""
        model = lambda dims: {  # noqa: E731
            "class_name": "MLPModel", "hidden_dims": list(dims), "activation": self.activation,
            "obs_normalization": self.obs_normalization,
        }
        actor = model(self.actor_hidden_dims)
        actor["distribution_cfg"] = {"class_name": "GaussianDistribution", "init_std": self.init_noise_std}
        return {
            "num_steps_per_env": self.num_steps_per_env,
            "save_interval": save_interval,
            "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
            "actor": actor,
            "critic": model(self.critic_hidden_dims),
            "algorithm": {
                "class_name": "newton_servo.ppo_graph:GraphedPPO", "graph_update": self.cuda_graph_update,
                "learning_rate": self.learning_rate, "schedule": self.schedule,
                "desired_kl": self.desired_kl, "num_learning_epochs": self.num_learning_epochs,
                "num_mini_batches": self.num_mini_batches, "gamma": self.gamma, "lam": self.lam,
                "clip_param": self.clip_param, "entropy_coef": self.entropy_coef,
                "value_loss_coef": self.value_loss_coef, "max_grad_norm": self.max_grad_norm,
                "use_clipped_value_loss": True,
            },
            "check_for_nan": True,
        }


@dataclass(frozen=True)
class TrainConfig:
    """One training run."""

    env: EnvConfig = field(default_factory=EnvConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    budget_env_steps: int = 20_000_000
    """Training budget in environment steps; the same for every curriculum (matched budgets)."""
    iterations: int = 0
    """If positive, the number of PPO iterations, overriding the budget."""
    save_interval: int = 50
    """Iterations between checkpoints."""
    seed: int = 0

    @property
    def steps_per_iteration(self) -> int:
        return self.env.num_envs * self.ppo.num_steps_per_env

    @property
    def total_iterations(self) -> int:
        if self.iterations > 0:
            return self.iterations
        return max(1, math.ceil(self.budget_env_steps / self.steps_per_iteration))


def resolve_device(device: str | None) -> str:
    """`auto` (or None): the first CUDA device when torch and Warp both see one, else the CPU."""
    import warp as wp  # noqa: PLC0415

    if device in (None, "auto"):
        return "cuda:0" if torch.cuda.is_available() and wp.is_cuda_available() else "cpu"
    if device.startswith("cuda") and not (torch.cuda.is_available() and wp.is_cuda_available()):
        raise ConfigError(f"device '{device}' asked for, but no CUDA device is available")
    if device != "cpu" and not device.startswith("cuda"):
        raise ConfigError(f"device must be cpu, cuda, cuda:N or auto, got '{device}'")
    if device.startswith("cuda:"):
        index = device.split(":", 1)[1]
        if not index.isdigit():
            raise ConfigError(f"device must be cpu, cuda, cuda:N or auto, got '{device}'")
        if int(index) >= torch.cuda.device_count():
            raise ConfigError(f"device '{device}' asked for, but this machine has {torch.cuda.device_count()} CUDA "
                              f"device(s): cuda:0 to cuda:{torch.cuda.device_count() - 1}")
    return "cuda:0" if device == "cuda" else device


def default_run_dir(cfg: TrainConfig) -> pathlib.Path:
    """`logs/servo__{curriculum}-{obs}__{seed}__{time}` (cleanrl's run-name shape)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return REPO_ROOT / "logs" / f"servo__{cfg.curriculum.kind}-{cfg.env.obs}__{cfg.seed}__{stamp}"


def load_run_config(run_dir) -> TrainConfig:
    path = pathlib.Path(run_dir) / "config.json"
    if not path.is_file():
        raise RunError(f"{run_dir} holds no run to resume (no config.json)")
    import json  # noqa: PLC0415

    try:
        data = json.loads(path.read_text())
        return from_dict(TrainConfig, data["train"])
    except (ValueError, KeyError) as exc:
        raise RunError(f"{path} is not a readable run config ({exc})") from None


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % (2**32))


def train(cfg: TrainConfig, run_dir, resume: bool = False, print_every: int = 1, quiet: bool = False,
          on_runner=None, record_every: int = 0):
    """Train into `run_dir` (a new one, or an existing one with `resume`) and export the final policy (only once
    trained to the end: a run stopped early by `stop_requested` has its last checkpoint, for `resume`).

    `on_runner(runner)` is called once the runner exists (to hook signals); with `record_every` > 0,
    one environment's episode is recorded to Rerun every that many iterations. Returns the runner:
    its `history` holds one row per iteration and `train_wall_s` the training time.
    """
    from newton_servo.runner import dist_info  # noqa: PLC0415

    _, rank, _ = dist_info()
    with run_lock(run_dir) if rank == 0 else contextlib.nullcontext():  # one process trains a run at a time
        return _train(cfg, pathlib.Path(run_dir), resume, print_every, quiet, on_runner, record_every)


def _train(cfg: TrainConfig, run_dir: pathlib.Path, resume: bool, print_every: int, quiet: bool, on_runner,
           record_every: int):
    from newton_servo.env import ServoEnv  # noqa: PLC0415
    from newton_servo.runner import ServoRunner, dist_info  # noqa: PLC0415

    world, rank, _ = dist_info()
    if resume:  # the saved config wins: a resumed run continues the same experiment, on `cfg`'s device
        saved = load_run_config(run_dir)
        cfg = dataclasses.replace(saved, env=dataclasses.replace(saved.env, device=cfg.env.device))
    elif rank == 0 and ((run_dir / "config.json").exists() or list(run_dir.glob("model_*.pt"))):
        raise RunError(f"{run_dir} already holds a run; pass --resume to continue it or choose another --run-dir")
    seed = rank_seed(cfg.seed, rank)
    seed_everything(seed)
    env = ServoEnv(dataclasses.replace(cfg.env, seed=seed))
    meta = {"train": to_dict(cfg), "obs": cfg.env.obs, "num_obs": env.num_obs, "num_critic_obs": env.num_critic_obs,
            "world_size": world, "rank_seeds": [rank_seed(cfg.seed, r) for r in range(world)]}
    rsl_cfg = cfg.ppo.to_rsl_rl(cfg.save_interval)
    rsl_cfg["run_name"] = run_dir.name
    stdout = sys.stdout
    if quiet:
        sys.stdout = io.StringIO()  # rsl-rl prints its models on construction
    try:
        runner = ServoRunner(env, rsl_cfg, str(run_dir), cfg.env.device, cfg.curriculum, cfg.total_iterations, meta,
                             print_every=print_every)
    finally:
        sys.stdout = stdout
    if on_runner is not None:
        on_runner(runner)
    if record_every > 0:
        from newton_servo.recording import TrainingRecorder  # noqa: PLC0415

        runner.iteration_hooks.append(TrainingRecorder(run_dir / "recordings", record_every))
    if resume:
        found = latest_good_checkpoint(run_dir, map_location=cfg.env.device)
        if found is not None:
            path, data = found
            runner.alg.load(data, None, strict=True)
            runner.current_learning_iteration = int(data["iter"])
            runner.history = [r for r in read_curves(run_dir) if r["iteration"] <= runner.current_learning_iteration]
            print(f"[newton-servo] resuming {run_dir.name} from {path.name} (iteration {data['iter']}, "
                  f"curriculum p = {runner.progress(runner.current_learning_iteration):.2f})")
        else:
            print(f"[newton-servo] no loadable checkpoint in {run_dir}; starting it from iteration 0")
    elif rank == 0:
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_json(run_dir / "config.json", {"train": to_dict(cfg), "git": git_revision(), "world_size": world,
                                                    "command": sys.argv, "created": time.strftime("%Y-%m-%d %H:%M:%S")})
    t0 = time.time()
    if runner.current_learning_iteration < cfg.total_iterations:
        runner.learn()
    runner.train_wall_s = time.time() - t0
    if rank == 0 and run_finished(runner):  # a run stopped early keeps its checkpoint, to be resumed, and no policy
        export_policy(runner, run_dir)
    return runner


def run_finished(runner) -> bool:
    """Whether the runner trained to its total (not stopped early by a signal)."""
    return runner.current_learning_iteration >= runner.total_iterations


def rank_seed(seed: int, rank: int) -> int:
    """Each torchrun rank draws its own episodes: seed + 1000 rank."""
    return seed + 1000 * rank


def export_policy(runner, run_dir) -> None:
    """Final policy as ONNX and TorchScript, written atomically."""
    run_dir = pathlib.Path(run_dir)
    stdout = sys.stdout
    sys.stdout = io.StringIO()
    try:
        atomic_export(run_dir / "policy.pt", lambda p: runner.export_policy_to_jit(str(p.parent), p.name))
        export_onnx(runner, run_dir / "policy.onnx")
    finally:
        sys.stdout = stdout


def export_onnx(runner, path) -> None:
    """The policy as one self-contained ONNX file, written atomically.

    torch.onnx puts the weights in a side file named after the file it writes (here a temporary name), so
    the model is exported into a scratch folder, read back with its weights, and saved as a single file."""
    import onnx  # noqa: PLC0415

    path = pathlib.Path(path)
    with tempfile.TemporaryDirectory(dir=path.parent, prefix=".onnx-") as scratch:
        runner.export_policy_to_onnx(scratch, path.name)
        model = onnx.load(str(pathlib.Path(scratch) / path.name))  # with the external weights, now inline
    atomic_export(path, lambda p: onnx.save_model(model, str(p)))
