"""What a training run is: PPO's settings, the run's budget and seed, and the config a run directory holds.

`make_train_config` is the one place a run's config is put together from its few choices (curriculum, observation,
perception, seed, size, budget, device) plus any field overrides; the main job's CLI and the study both use it.
"""

from __future__ import annotations

import json
import math
import pathlib
import time
from dataclasses import dataclass, field, replace

from newton_servo.config import REPO_ROOT, ConfigError, EnvConfig, apply_overrides, from_dict, validate_env_config
from newton_servo.config.presets import preset_overrides
from newton_servo.devices import resolve_device
from newton_servo.rl.curriculum import CurriculumConfig
from newton_servo.rl.selection import SELECTIONS
from newton_servo.runio import RunError, list_checkpoints, read_json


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
    entropy_coef: float = 0.005
    """Weight of the policy's entropy bonus (the recipe of results/recipe/: the first round's winner, which the
    second round's did not beat on its held-out seeds; IsaacLab's quadcopter uses 0)."""
    entropy_anneal_fraction: float = 0.0
    """The last fraction of the iterations over which the entropy bonus falls linearly to 0 (0: constant)."""
    value_loss_coef: float = 1.0
    max_grad_norm: float = 1.0
    obs_normalization: bool = False
    cuda_graph_update: bool = True
    """On one GPU, replay the whole PPO update as a CUDA graph (`GraphedPPO`; same mathematics as rsl-rl's)."""
    compile_update: bool = False
    """On a CPU, the update's mini-batch losses (the actor's and critic's forward and backward passes with them)
    compiled by `torch.compile` (TorchInductor's C++; a compiler must be installed). On the 2-core CPU the main job
    trained in 160.5 s against 192.4 s eagerly with TorchInductor's cache of an earlier run, but in 223.1 s when it
    compiled cold (README, 'Training in seconds'). Refused on CUDA, where the compiled losses' graph replay did not
    match the eager update."""
    fused_losses: bool = True
    """The update's mini-batch losses and their gradients (the log probability, ratio, clipped surrogate and value
    loss, entropy, KL and the adaptive learning rate) in two Warp kernels instead of torch's element-wise chains
    (`newton_servo.rl.ppo_fused`; equal to rsl-rl's update to float32 rounding), where they cover the configuration:
    MLP models, Adam, one process, no `compile_update` (elsewhere rsl-rl's update). Measured on one H200
    (2026-12-25): the iteration at 4,096 environments 16.8 ms against 21.1 ms, the main job's 407 iterations 7.8-8.1
    s against 9.8-10.0 s; on the 2-core CPU the update 239-255 ms against 268-277 ms at 1,024 (README, 'Training in
    seconds'). False: torch's losses, rsl-rl's update as it is."""
    cuda_graph_rollout: bool = True
    """On one GPU, replay each iteration's collection as one CUDA graph (`newton_servo.rl.rollout`; the same body as
    the eager rollout, the actor sampling as mean + std x N(0, 1)). Measured on one H100 (2026-12-22): the main job
    trains in 10.9 s against 16.8-17.7 s eagerly, seeds 0-4 all at the recipe's targets."""
    rnn_type: str = ""
    """'' (an MLP actor and critic), or 'gru' / 'lstm': rsl-rl's `RNNModel` for both, a recurrent layer before the
    MLP (issue 27's memory policies; the update then runs as rsl-rl's, not as one graph)."""
    rnn_hidden_dim: int = 64
    """The recurrent layer's size."""
    rnn_num_layers: int = 1
    cnn_channels: tuple[int, ...] = (8, 16)
    """A pixel policy's (`--obs mask`) convolutions: rsl-rl's `CNNModel` for the actor, its output channels..."""
    cnn_kernels: tuple[int, ...] = (5, 3)
    """...kernel sizes..."""
    cnn_strides: tuple[int, ...] = (2, 2)
    """...and strides; its flattened features join the proprioception before the MLP (the critic stays the MLP on
    the 1-D privileged observation)."""

    def entropy_coef_at(self, iteration: int, total: int) -> float:
        """The entropy bonus's weight at `iteration` (0-based) of `total`: `entropy_coef`, falling linearly to 0 over
        the last `entropy_anneal_fraction` of the iterations (reaching 0 at the last one)."""
        if self.entropy_anneal_fraction <= 0.0 or total <= 1:
            return self.entropy_coef
        start = (1.0 - self.entropy_anneal_fraction) * (total - 1)
        if iteration <= start:
            return self.entropy_coef
        return self.entropy_coef * max(0.0, (total - 1 - iteration) / max(total - 1 - start, 1e-9))

    def cnn_cfg(self) -> dict:
        """rsl-rl's `CNN` settings of a pixel policy."""
        return {"output_channels": list(self.cnn_channels), "kernel_size": list(self.cnn_kernels),
                "stride": list(self.cnn_strides), "activation": self.activation, "flatten": True}

    def to_rsl_rl(self, save_interval: int, image: bool = False) -> dict:
        """rsl-rl 5.5's train config, built from a copy (rsl-rl edits the dict it gets); `image`: the actor also sees
        the observation group `image` through a CNN."""
        if self.rnn_type not in ("", "gru", "lstm"):
            raise ConfigError(f"ppo.rnn_type must be '', gru or lstm, got '{self.rnn_type}'")
        rnn = {"rnn_type": self.rnn_type, "rnn_hidden_dim": self.rnn_hidden_dim,
               "rnn_num_layers": self.rnn_num_layers} if self.rnn_type else {}
        model = lambda dims: {  # noqa: E731
            "class_name": "RNNModel" if rnn else "MLPModel", "hidden_dims": list(dims), "activation": self.activation,
            "obs_normalization": self.obs_normalization, **rnn,
        }
        actor = model(self.actor_hidden_dims)
        actor["distribution_cfg"] = {"class_name": "GaussianDistribution", "init_std": self.init_noise_std}
        if image:
            if rnn:
                raise ConfigError("a pixel policy (--obs mask) with ppo.rnn_type is not supported")
            actor.update(class_name="CNNModel", cnn_cfg=self.cnn_cfg())
        return {
            "num_steps_per_env": self.num_steps_per_env,
            "save_interval": save_interval,
            "obs_groups": {"actor": ["policy", "image"] if image else ["policy"], "critic": ["critic"]},
            "actor": actor,
            "critic": model(self.critic_hidden_dims),
            "algorithm": {
                "class_name": "newton_servo.rl.ppo_graph:GraphedPPO", "graph_update": self.cuda_graph_update,
                "compile_update": self.compile_update, "fused_losses": self.fused_losses,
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
class APGConfig:
    """Analytic policy gradients (`algorithm = 'apg'`, issue 29): the actor trained by back-propagating the servo
    reward through the differentiable rollout (`newton_servo.rl.diff_policy`), window after window."""

    horizon: int = 64
    """Policy steps on the tape per window (one iteration); the next window goes on from where it ended."""
    learning_rate: float = 3e-3
    """Adam's step size."""
    final_lr_fraction: float = 1.0
    """The step size decays linearly to this fraction of `learning_rate` over the run (its iterations, or its time
    limit where that comes first); 1: constant."""
    ema_decay: float = 0.9
    """The checkpoints and the exported policy are an exponential moving average of the actor's parameters with this
    decay per iteration (0: the last iterate itself)."""
    max_grad_norm: float = 1.0
    """The gradient's global norm is clipped to this."""
    time_limit_s: float = 0.0
    """Train at most this long [s] (0: train the budget's iterations): the run stops after the window past which
    another at that window's pace would cross it; the warm-up window that compiles the kernels comes before the
    clock starts."""
    attempts_time_s: float = 0.0
    """With > 0: attempts of `time_limit_s` each, from fresh initial policies (seeds `seed`, `seed` + ATTEMPT_STRIDE,
    ...), each attempt's policy scored on `validation_episodes` rasterised hard-static episodes of their own episode
    set (`newton_servo.evaluation.apg_attempts`), until one meets `validation_success` and `validation_survival` or
    another would end past this many seconds of the run [s]; the run's policy is the first that met them, else the
    best validated. 0: one attempt, no validation."""
    validation_episodes: int = 400
    """`attempts_time_s`: rasterised episodes that score an attempt (their env-steps count in the run's)."""
    validation_success: float = 0.45
    """`attempts_time_s`: the validation success an attempt must reach to end the run (the paper's level is 0.38;
    the margin is for the validation's sampling error)."""
    validation_survival: float = 0.98
    """`attempts_time_s`: the validation survival an attempt must reach to end the run (the level: 0.97)."""
    selection_key: str = "window_return"
    """What `policy_selection = 'best'` scores windows by (`newton_servo.rl.apg.SELECTION_KEYS`): 'window_return',
    each environment's reward over the window; or 'alive_return', its reward up to the step it crashed, as the
    environment, which ends a crashed episode, would have paid it (computed, and in the curves, only then)."""
    output_gain: float = 0.01
    """The actor's last layer starts at rsl-rl's initial weights times this (actions near 0: about hover)."""
    edge_softness_px: float = 2.0
    """Width of the soft visibility's ramp at the image borders [px] (the analytic cue's)."""
    crash_weight: float = 0.0
    """From a crash to its window's end the drone forfeits the reward's positive terms and pays this times their most
    per step, growing with its distance beyond the bounds (`newton_servo.kernels.diff.accumulate_servo_loss`): the
    termination's lost return as a cost with a gradient. 0: SPEC 4's reward, crash or not."""
    hold_crashed: bool = False
    """Hold a crashed drone at rest where it is, from the policy step after its crash to its window's end
    (`newton_servo.kernels.diff.hold_crashed_drones`), instead of flying it on under its actions, whose spin-up the
    explicit integration can carry past float range. False: it flies on."""
    depth_pull: float = 0.0
    """A term of the training loss alone, this times |depth - d*| per second where the target is seen
    (`newton_servo.kernels.diff.accumulate_servo_loss`): a pull to the set distance that SPEC 4's depth term, whose
    slope fades as exp(-|error|), gives little of from afar. The windows' returns, the critic's targets and every
    evaluation are SPEC 4's reward. 0: none."""
    height_pull: float = 0.0
    """A term of the training loss alone, this times the squared height outside SPEC 4's safe band [m^2] per second
    (the same kernel's): where the environment would end a drone's episode at its bounds, the window flies it on, so
    the reward's own weight leaves a slow climb through the ceiling almost free. 0: none."""
    center_pull: float = 0.0
    """A term of the training loss alone, this times |(u, v)| (the cue's normalised offset from the image centre) per
    second where the target is seen (the same kernel's): SPEC 4's centre term is a Gaussian, whose slope vanishes near
    the centre, so a policy held a little off it is hardly pulled in. 0: none."""
    gamma: float = 0.99
    """SHAC: the discount of the critic's value at a window's end (gamma^horizon weighs it in the actor's loss)."""
    critic_hidden_dims: tuple[int, ...] = (64, 64)
    """SHAC: the critic's MLP (ELU) on the observation and the height."""
    critic_learning_rate: float = 1e-3
    critic_epochs: int = 8
    """SHAC: Adam steps of the critic on each window's targets."""
    critic_lambda: float = -1.0
    """SHAC: fit the critic to TD(lambda) returns of every step of the window, with this lambda in [0, 1] (Xu et al.'s
    targets); < 0: to one bootstrapped return per window start."""
    critic_warmup: int = 10
    """SHAC: iterations whose actor step leaves the critic's value out (it is being fitted)."""
    curriculum: bool = False
    """Draw the episodes from the run's curriculum (`--curriculum`, SPEC 5) as PPO does, its progress p ramping over
    the run's iterations or its time limit, whichever is further on (so a time-limited run's schedule follows the
    clock, not bit for bit reproducible); `policy_selection = 'best'` then scores windows on the hard end only.
    False: the final (hard) task throughout."""
    exploration_std: float = 0.0
    """The std of a Gaussian added to the actor's raw actions in training windows (SHAC's stochastic actor,
    reparameterised: drawn before each window, the gradient through the mean; `newton_servo.rl.diff_policy`); the
    checkpoints, exports and evaluations act with the mean. 0: the deterministic actor."""
    window_graph: bool = True
    """Replay each window's forward pass, backward pass and gradient clearing as Warp graphs (CPU or CUDA), the
    actor's torch layers between them (`newton_servo.rl.window_graph`; on a CPU the same results bit for bit):
    Python's cost of each Warp launch is paid once, when the second window records them."""


ALGORITHMS = ("ppo", "apg", "shac")


@dataclass(frozen=True)
class TrainConfig:
    """One training run."""

    env: EnvConfig = field(default_factory=EnvConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    algorithm: str = "ppo"
    """'ppo' (rsl-rl, the default), 'apg' (analytic policy gradients) or 'shac' (APG with a critic's value at each
    window's end, Xu et al. 2022), both `newton_servo.rl.apg`."""
    apg: APGConfig = field(default_factory=APGConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    budget_env_steps: int = 20_000_000
    """Training budget in environment steps, over all torchrun ranks together; the same for every curriculum
    (matched budgets)."""
    iterations: int = 0
    """If positive, the number of PPO iterations (of each torchrun rank), overriding the budget."""
    save_interval: int = 50
    """Iterations between checkpoints."""
    seed: int = 0
    init_at_random_ep_len: bool = True
    """Start training with every environment at a random point of its episode (uniform in [0, max length)), as
    IsaacLab does, so that the environments do not all time out, and reset, at the same step (the recipe of
    results/recipe/)."""
    policy_selection: str = "last"
    """The policy a run hands on (evaluations, `policy.onnx`): 'last' (the final iteration's) or 'best' (the best on
    the curriculum's hard end by the training curves alone, `newton_servo.rl.selection`)."""
    selection_window: int = 10
    """Iterations whose mean episode reward scores a policy under `policy_selection = 'best'`."""

    def __post_init__(self):
        if self.algorithm not in ALGORITHMS:
            raise ConfigError(f"algorithm must be one of {', '.join(ALGORITHMS)}, got {self.algorithm!r}")
        if self.policy_selection not in SELECTIONS:
            raise ConfigError(f"policy_selection must be one of {', '.join(SELECTIONS)}, got {self.policy_selection!r}")
        if self.selection_window < 1:
            raise ConfigError(f"selection_window must be >= 1 iteration, got {self.selection_window}")
        if self.ppo.compile_update and str(self.env.device).startswith("cuda"):
            raise ConfigError("ppo.compile_update is for a CPU's update (on CUDA its graph replay did not match the "
                              "eager update); train without it on a GPU")
        if self.ppo.compile_update and self.ppo.rnn_type:
            raise ConfigError(f"ppo.compile_update covers MLP models, not ppo.rnn_type={self.ppo.rnn_type!r}")

    @property
    def steps_per_iteration(self) -> int:
        """Env-steps of one iteration of one process (torchrun rank): its `env.num_envs` x `num_steps_per_env` (PPO)
        or x `apg.horizon` (APG)."""
        return self.env.num_envs * self.steps_per_env

    @property
    def steps_per_env(self) -> int:
        return self.apg.horizon if self.algorithm in ("apg", "shac") else self.ppo.num_steps_per_env

    def rank_iterations(self, world_size: int = 1) -> int:
        """PPO iterations of each of `world_size` torchrun ranks: `iterations` where set, else the budget shared
        by the ranks (`iterations_per_rank`)."""
        if self.iterations > 0:
            return self.iterations
        return iterations_per_rank(self.budget_env_steps, self.env.num_envs, self.steps_per_env, world_size)

    def env_steps_total(self, world_size: int = 1) -> int:
        """Env-steps the `world_size` ranks train together."""
        return self.rank_iterations(world_size) * self.steps_per_iteration * world_size

    @property
    def total_iterations(self) -> int:
        """PPO iterations of a run in one process (`rank_iterations(1)`)."""
        return self.rank_iterations(1)


def iterations_per_rank(budget_env_steps: int, num_envs_per_rank: int, num_steps_per_env: int,
                        world_size: int = 1) -> int:
    """PPO iterations each of `world_size` ranks trains for the ranks together to train `budget_env_steps`.

    One iteration of all ranks is num_envs_per_rank x num_steps_per_env x world_size env-steps, so
        iterations = max(1, ceil(budget / (num_envs_per_rank x num_steps_per_env x world_size))):
    rounded up, the ranks train at least the budget and less than one iteration of all ranks more.
    """
    return max(1, math.ceil(budget_env_steps / (num_envs_per_rank * num_steps_per_env * world_size)))


def make_train_config(device: str, num_envs: int, budget_env_steps: int, curriculum: str = "visual", obs: str = "full",
                      perception: str = "rasterised", seed: int = 0, scene: str | None = None,
                      iterations: int | None = None, save_interval: int | None = None,
                      overrides: dict | None = None, realism: str = "ideal") -> TrainConfig:
    """The TrainConfig of a run: these choices, the realism preset's fields, then `scene` and `overrides` (dotted
    config fields, checked), validated."""
    changes = {"env.device": device, "env.num_envs": num_envs, "env.obs": obs, "env.perception.mode": perception,
               "curriculum.kind": curriculum, "seed": seed, "budget_env_steps": budget_env_steps,
               **{f"env.{k}": v for k, v in preset_overrides(realism).items()}}
    if scene:
        changes["env.scene.usd_path"] = str(pathlib.Path(scene).resolve())
    if iterations:
        changes["iterations"] = iterations
    if save_interval:
        changes["save_interval"] = save_interval
    changes.update(overrides or {})
    cfg = apply_overrides(TrainConfig(), changes)
    validate_env_config(cfg.env)
    return cfg


def resume_config(run_dir, device: str | None = None) -> TrainConfig:
    """The saved config of the run in `run_dir`, on `device` (default: the run's own; the device does not change the
    experiment)."""
    cfg = load_run_config(run_dir)
    try:
        resolved = resolve_device(device or cfg.env.device)
    except ConfigError as exc:
        if device:
            raise
        raise ConfigError(f"{exc}; the run was trained on {cfg.env.device}: pass --device cpu to go on here") from None
    return replace(cfg, env=replace(cfg.env, device=resolved))


def default_run_dir(cfg: TrainConfig) -> pathlib.Path:
    """`logs/servo__{curriculum}-{obs}__{seed}__{time}` (cleanrl's run-name shape)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return REPO_ROOT / "logs" / f"servo__{cfg.curriculum.kind}-{cfg.env.obs}__{cfg.seed}__{stamp}"


def load_run_config(run_dir) -> TrainConfig:
    """The TrainConfig a run directory was made with (RunError if it holds none or an unreadable one), its scene
    located: the run's own copy where it has one (`SceneConfig.located`)."""
    path = pathlib.Path(run_dir) / "config.json"
    if not path.is_file():
        raise RunError(f"{run_dir} holds no run to resume (no config.json)")
    try:
        data = json.loads(path.read_text())
        cfg = from_dict(TrainConfig, data["train"])
    except (ValueError, KeyError) as exc:
        raise RunError(f"{path} is not a readable run config ({exc})") from None
    return replace(cfg, env=replace(cfg.env, scene=cfg.env.scene.located(run_dir)))


def recorded_config(cfg: TrainConfig, run_dir) -> TrainConfig:
    """`cfg` as the run in `run_dir` records it (config.json, checkpoints): its scene named with no machine path."""
    return replace(cfg, env=replace(cfg.env, scene=cfg.env.scene.recorded(run_dir)))


def run_world_size(run_dir) -> int:
    """The torchrun ranks the run in `run_dir` trains over (its config.json's `world_size`; 1 where not recorded)."""
    return int(read_json(pathlib.Path(run_dir) / "config.json", "world_size") or 1)


def run_done(run_dir) -> bool:
    """Trained to its total: the exported policy and a checkpoint of the last iteration (a run stopped early
    keeps checkpoints to resume from, but exports no policy)."""
    run_dir = pathlib.Path(run_dir)
    if not ((run_dir / "policy.onnx").is_file() and (run_dir / "curves.csv").is_file()):
        return False
    try:
        total = load_run_config(run_dir).rank_iterations(run_world_size(run_dir))
    except RunError:
        return False
    ckpts = list_checkpoints(run_dir)
    return bool(ckpts) and ckpts[0][0] >= total
