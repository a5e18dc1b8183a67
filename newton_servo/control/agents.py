"""What acts in an evaluation: a trained policy from a checkpoint, or a classical servo controller.

An agent maps the environment's observations to a (N, 4) action and is told which environments reset.
"""

from __future__ import annotations

import json
import pathlib
import sys

import torch
from tensordict import TensorDict

from newton_servo.config import OBS_DIMS, REPO_ROOT
from newton_servo.control.controllers import CONTROLLERS, ClassicalServo, SearchConfig, ServoGains
from newton_servo.runio import RunError, load_checkpoint

DEFAULT_GAINS = REPO_ROOT / "configs" / "classical_gains.json"


class FunctionAgent:
    """Any policy as an evaluation agent: `act(obs)` maps a batch of policy observations (numpy, one row per
    environment, the observation variant's numbers) to a batch of actions in [-1, 1] (numpy or torch), as the
    policies of other libraries act (Stable-Baselines3's `model.predict(obs, deterministic=True)[0]`, skrl's or a
    cleanrl-style actor's mean). Memoryless: `reset` does nothing."""

    def __init__(self, act, device: str = "cpu", name: str = "policy"):
        self.act, self.device, self.name = act, device, name

    def reset(self, done: torch.Tensor | None = None) -> None:
        pass

    @torch.inference_mode()
    def __call__(self, obs: TensorDict, obs_full: torch.Tensor) -> torch.Tensor:
        out = self.act(obs["policy"].cpu().numpy())
        return torch.as_tensor(out, dtype=torch.float32, device=self.device).reshape(obs["policy"].shape[0], -1)


class PolicyAgent:
    """The deterministic (mean) action of a trained actor."""

    def __init__(self, checkpoint: str | pathlib.Path, device: str):
        data = load_checkpoint(checkpoint, map_location=device)
        meta = data["infos"]["newton_servo"]
        self.meta = meta
        self.obs = meta["obs"]
        self.num_obs = int(meta["num_obs"])
        self.actor = build_actor(meta["train"]["ppo"], self.num_obs, device, meta.get("image_shape"))
        self.recurrent = self.actor.is_recurrent

        try:
            self.actor.load_state_dict(data["actor_state_dict"])
        except RuntimeError:
            raise RunError(f"{checkpoint}: actor weights do not match its recorded architecture") from None
        self.actor.eval()
        self.name = pathlib.Path(checkpoint).parent.name

    def check_obs(self, obs_variant: str) -> None:
        check_obs_size("the checkpoint's policy", self.num_obs, self.obs, obs_variant)

    @torch.inference_mode()
    def reset(self, done: torch.Tensor | None = None) -> None:
        """A recurrent actor forgets the environments that reset (all when `done` is None)."""
        if self.recurrent:
            self.actor.reset(None if done is None else (done > 0.5).float())

    @torch.inference_mode()
    def __call__(self, obs: TensorDict, obs_full: torch.Tensor) -> torch.Tensor:
        return self.actor(obs)


def build_actor(ppo: dict, num_obs: int, device: str, image_shape=None):
    """rsl-rl's actor as PPOConfig `ppo` (a checkpoint's record of it) builds it: an MLP, or with `rnn_type` a
    GRU/LSTM before the MLP, or with `image_shape` (C, H, W) a CNN beside it (PPOConfig.cnn_cfg's settings)."""
    from rsl_rl.models import CNNModel, MLPModel, RNNModel  # noqa: PLC0415 (defers rsl-rl, seconds to import)

    groups = {"policy": torch.zeros(1, num_obs, device=device)}
    extra, cls = {}, MLPModel
    if ppo.get("rnn_type"):
        extra, cls = {"rnn_type": ppo["rnn_type"], "rnn_hidden_dim": int(ppo["rnn_hidden_dim"]),
                      "rnn_num_layers": int(ppo["rnn_num_layers"])}, RNNModel
    if image_shape is not None:
        groups["image"] = torch.zeros(1, *image_shape, device=device)
        cnn = {"output_channels": list(ppo["cnn_channels"]), "kernel_size": list(ppo["cnn_kernels"]),
               "stride": list(ppo["cnn_strides"]), "activation": ppo["activation"], "flatten": True}
        extra, cls = {"cnn_cfg": cnn}, CNNModel
    return cls(
        TensorDict(groups, batch_size=[1]), {"actor": list(groups)}, "actor", 4,
        hidden_dims=list(ppo["actor_hidden_dims"]), activation=ppo["activation"],
        obs_normalization=ppo["obs_normalization"],
        distribution_cfg={"class_name": "GaussianDistribution", "init_std": ppo["init_noise_std"]}, **extra,
    ).to(device)


def check_obs_size(what: str, num_obs: int, trained: str, obs_variant: str) -> None:
    """RunError unless observation variant `obs_variant` has the `num_obs` entries a policy (`what`, trained on
    variant `trained`) takes."""
    if OBS_DIMS[obs_variant] != num_obs:
        raise RunError(f"{what} takes {num_obs}D observations ('{trained}'), but --obs {obs_variant} gives "
                       f"{OBS_DIMS[obs_variant]}D")


class ClassicalAgent:
    """A classical servo controller acting on the full 12D observation."""

    def __init__(self, controller: ClassicalServo):
        self.controller = controller
        self.name = controller.name

    def reset(self, done: torch.Tensor | None = None) -> None:
        self.controller.reset(done)

    def __call__(self, obs: TensorDict, obs_full: torch.Tensor) -> torch.Tensor:
        return self.controller(obs_full)


def load_gains(kind: str, path: str | pathlib.Path | None = None) -> ServoGains:
    """The frozen tuned gains of `kind` from `path` (default configs/classical_gains.json, where a controller not
    tuned yet gets the default gains); a file given explicitly must hold gains for `kind`."""
    given = path is not None
    path = pathlib.Path(path) if given else DEFAULT_GAINS
    if not path.is_file():
        if given:
            raise RunError(f"gains file not found: {path}")
        return _untuned(kind, f"{path} is missing")
    try:
        data = json.loads(path.read_text())
        if kind not in data:
            if given:
                raise RunError(f"{path} holds no gains for {kind} (it has: {', '.join(data) or 'none'})")
            return _untuned(kind, f"{path} holds none for it")
        values = data[kind]["gains"]
        if not isinstance(values, dict) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                   for v in values.values()):
            raise TypeError("'gains' must map each gain to a number")
        return ServoGains(**values)
    except (ValueError, KeyError, TypeError) as exc:
        raise RunError(f"{path}: no usable gains for {kind} ({exc})") from None


_WARNED: set = set()


def _untuned(kind: str, why: str) -> ServoGains:
    """The hand-set gains, said aloud (once per process and reason): numbers made with them are not the tuned
    controller's."""
    if (kind, why) not in _WARNED:
        _WARNED.add((kind, why))
        print(f"[newton-servo] warning: no tuned gains for {kind} ({why}); using the hand-set defaults",
              file=sys.stderr)
    return ServoGains()


def make_classical(kind: str, env, gains: ServoGains | None = None, gain_matrix=None,
                   search: SearchConfig | None = None) -> ClassicalAgent:
    """A classical controller for `env` with `gains` (default: the tuned ones), or per-env `gain_matrix`; with
    `search`, it searches for a lost target."""
    if kind not in CONTROLLERS:
        raise ValueError(f"unknown controller '{kind}' (choose from {', '.join(CONTROLLERS)})")
    gains = load_gains(kind) if gains is None else gains
    ctrl = ClassicalServo(
        gains, depth=kind == CONTROLLERS[1], num_envs=env.num_envs, thrust_to_weight=env.servo.scene.thrust_to_weight,
        desired_depth_norm=env.cfg.reward.desired_depth_m / env.cfg.perception.depth_range_m,
        policy_dt_s=env.cfg.sim.policy_dt_s, device=env.device, gain_matrix=gain_matrix, search=search,
    )
    return ClassicalAgent(ctrl)
