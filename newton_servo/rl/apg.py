"""Analytic policy gradients (`train.py --algorithm apg`, issue 29): the actor learns by back-propagating the servo
reward through the differentiable rollout, on the final (hard) task, or (`apg.curriculum`) on the run's curriculum.

Each iteration runs one window of `apg.horizon` policy steps of every environment on a `wp.Tape`
(`PolicyRollout`: XPBD, the analytic cue, the reward's terms), takes the gradient of the window's mean return with
respect to the actor's weights, clips its global norm and steps Adam; the next window continues the episodes where
this one ended, re-drawing those that crashed or ran their length. The run folder is PPO's: `config.json`, the
checkpoints `model_<it>.pt` with the same actor (rsl-rl's `MLPModel`) and record, `curves.csv`, then `policy.onnx` /
`policy.pt`, so that `evaluate.py`, the exports and the studies take the policy unchanged. It trains on the
analytic-cue model and is evaluated, like every policy, in the rasterised environment.
"""

from __future__ import annotations

import dataclasses
import pathlib
import time

import numpy as np
import torch
import warp as wp

from newton_servo.config import TaskParams, to_dict
from newton_servo.control.agents import build_actor
from newton_servo.control.diff_realism import unsupported_realism
from newton_servo.control.diff_rollout import RolloutConfig
from newton_servo.kernels.policy_net import launch_compute_policy_obs
from newton_servo.kernels.records import OBS_FULL_DIM
from newton_servo.rl.critic import Critic, lambda_returns
from newton_servo.rl.curriculum import CurriculumConfig, task_params
from newton_servo.rl.curriculum import progress as curriculum_progress
from newton_servo.rl.diff_policy import PolicyRollout
from newton_servo.rl.export import export_actor
from newton_servo.rl.selection import BEST, window_score
from newton_servo.rl.train_config import TrainConfig, recorded_config
from newton_servo.runio import RunError, atomic_torch_save, atomic_write_json, git_revision, write_curves

CURVE_KEYS = ("iteration", "env_steps", "progress", "wall_s", "collect_s", "learn_s", "window_return", "alive_return",
              "grad_norm", "grad_finite", "episodes_done", "critic_loss", "episode_return")
"""The columns of an APG or SHAC run's curves.csv (its history's)."""

SELECTION_KEYS = ("window_return", "alive_return")
"""The columns of an APG run's history that `policy_selection = 'best'` may score (`apg.selection_key`)."""


@dataclasses.dataclass
class APGResult:
    run_dir: pathlib.Path
    iterations: int
    train_wall_s: float
    env_steps: int
    history: list[dict]


def apg_supported(cfg: TrainConfig) -> None:
    """RunError for what the APG trainer does not train (yet): other observations, recurrent or pixel actors, the
    realism the differentiable model does not carry (`newton_servo.control.diff_realism`)."""
    env, ppo = cfg.env, cfg.ppo
    if env.obs != "full":
        raise RunError(f"--algorithm apg trains the 12D observation (--obs full), not '{env.obs}'")
    if ppo.rnn_type:
        raise RunError("--algorithm apg trains an MLP actor; drop ppo.rnn_type")
    if ppo.obs_normalization:
        raise RunError("--algorithm apg trains without observation normalisation; drop ppo.obs_normalization")
    a = cfg.apg
    for ok, message in ((a.horizon >= 1, f"apg.horizon must be at least 1, got {a.horizon}"),
                        (a.learning_rate >= 0, f"apg.learning_rate must be >= 0, got {a.learning_rate}"),
                        (0.0 <= a.ema_decay < 1.0, f"apg.ema_decay must be in [0, 1), got {a.ema_decay}"),
                        (a.depth_pull >= 0.0, f"apg.depth_pull must be >= 0, got {a.depth_pull}"),
                        (a.height_pull >= 0.0, f"apg.height_pull must be >= 0, got {a.height_pull}"),
                        (a.center_pull >= 0.0, f"apg.center_pull must be >= 0, got {a.center_pull}"),
                        (a.exploration_std >= 0.0, f"apg.exploration_std must be >= 0, got {a.exploration_std}"),
                        (a.selection_key in SELECTION_KEYS,
                         f"apg.selection_key must be one of {', '.join(SELECTION_KEYS)}, got {a.selection_key!r}"),
                        (a.attempts_time_s >= 0.0, f"apg.attempts_time_s must be >= 0, got {a.attempts_time_s}"),
                        (a.attempts_time_s == 0.0 or a.time_limit_s > 0.0,
                         "apg.attempts_time_s needs apg.time_limit_s > 0 (each attempt's own limit)"),
                        (a.validation_episodes >= 1,
                         f"apg.validation_episodes must be at least 1, got {a.validation_episodes}"),
                        (0.0 <= a.validation_success <= 1.0 and 0.0 <= a.validation_survival <= 1.0,
                         "apg.validation_success and apg.validation_survival must be in [0, 1], got "
                         f"{a.validation_success}, {a.validation_survival}"),
                        (0.0 <= a.final_lr_fraction <= 1.0,
                         f"apg.final_lr_fraction must be in [0, 1], got {a.final_lr_fraction}")):
        if not ok:
            raise RunError(message)
    missing = unsupported_realism(env)
    if missing:
        raise RunError(f"--algorithm apg's differentiable model does not carry {', '.join(missing)}; leave them at "
                       "their defaults (its rotors, drag, wind, cue, proprioception and action latencies, camera rate, "
                       "sensor noise and vehicle randomisation are modelled)")


def initial_actor(cfg: TrainConfig):
    """rsl-rl's actor as PPO would start it (seeded), its last layer scaled by `apg.output_gain`."""
    torch.manual_seed(cfg.seed)
    actor = build_actor(to_dict(cfg.ppo), OBS_FULL_DIM, "cpu")
    last = [m for m in actor.mlp if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.mul_(cfg.apg.output_gain)
        last.bias.zero_()
    return actor


def actor_parameters(actor) -> list[np.ndarray]:
    return [t.detach().cpu().numpy().copy() for m in actor.mlp if isinstance(m, torch.nn.Linear)
            for t in (m.weight, m.bias)]


def load_parameters(actor, params: list[np.ndarray]) -> None:
    linears = [m for m in actor.mlp if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for m, w, b in zip(linears, params[0::2], params[1::2], strict=True):
            m.weight.copy_(torch.from_numpy(w))
            m.bias.copy_(torch.from_numpy(b))


def make_rollout(cfg: TrainConfig) -> PolicyRollout:
    """The differentiable rollout an APG or SHAC run of `cfg` trains on (its kernels not yet loaded)."""
    a = cfg.apg
    return PolicyRollout(dataclasses.replace(cfg.env, task=TaskParams()),
                         RolloutConfig(num_envs=cfg.env.num_envs, horizon=a.horizon,
                                       edge_softness_px=a.edge_softness_px, crash_weight=a.crash_weight,
                                       depth_pull=a.depth_pull, height_pull=a.height_pull, center_pull=a.center_pull,
                                       hold_crashed=a.hold_crashed),
                         tuple(cfg.ppo.actor_hidden_dims), cfg.ppo.activation, window_graph=a.window_graph,
                         exploration_std=a.exploration_std)


def train_apg(cfg: TrainConfig, run_dir, print_every: int = 10, quiet: bool = False,
              rollout: PolicyRollout | None = None) -> APGResult:
    """Train `cfg` with APG into the new run folder `run_dir` (module doc). `rollout`: one of `make_rollout(cfg)`'s
    that an earlier run warmed up (its kernels and graphs loaded): this run starts it afresh at `cfg.seed`, as a
    new one's warm-up would leave it, and spends no warm-up window."""
    apg_supported(cfg)
    run_dir = pathlib.Path(run_dir)
    if (run_dir / "config.json").exists():
        raise RunError(f"{run_dir} already holds a run; choose another --run-dir")
    curriculum = cfg.curriculum if cfg.apg.curriculum else None
    warm = rollout is not None
    rollout = rollout if warm else make_rollout(cfg)
    actor = initial_actor(cfg)
    params = [torch.from_numpy(p).requires_grad_(True) for p in actor_parameters(actor)]
    optimizer = torch.optim.Adam(params, lr=cfg.apg.learning_rate)
    average = [p.detach().clone() for p in params]  # the parameters' moving average (`apg.ema_decay`)
    record = recorded_config(cfg, run_dir)
    meta = {"train": to_dict(record), "obs": "full", "num_obs": OBS_FULL_DIM, "num_critic_obs": OBS_FULL_DIM,
            "world_size": 1, "rank_seeds": [cfg.seed], "algorithm": cfg.algorithm}
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(run_dir / "config.json", {"train": to_dict(record), "git": git_revision(), "world_size": 1,
                                                "created": time.strftime("%Y-%m-%d %H:%M:%S")})
    n, a = cfg.env.num_envs, cfg.apg
    critic = Critic(OBS_FULL_DIM, tuple(a.critic_hidden_dims), a.critic_learning_rate, cfg.seed,
                    wp.device_to_torch(cfg.env.device)) if cfg.algorithm == "shac" else None
    discount = a.gamma ** a.horizon
    if curriculum is not None:  # the first episodes are drawn on the curriculum's easy end
        rollout.set_task(task_params(curriculum, _task_progress(curriculum, 0.0)))
    if warm:
        rollout.restart(cfg.seed)
    else:
        warm_s = rollout.warm_up(cfg.seed)  # (the kernels compiled and loaded outside the clock; ends in start(seed))
        if not quiet:
            print(f"[newton-servo] {cfg.algorithm}: kernels compiled and loaded, one window run, in {warm_s:.1f} s "
                  "(not counted in the training time)", flush=True)
    total, history, t0 = cfg.total_iterations, [], time.time()
    episode_returns, running = [], np.zeros(n)
    it, critic_loss = 0, float("nan")
    best = BestWindows(cfg.selection_window, curriculum is not None, a.selection_key) \
        if cfg.policy_selection == "best" else None
    p_task = _task_progress(curriculum, 0.0)
    for it in range(1, total + 1):
        t_start = time.time()
        rollout.set_parameters([p.detach().numpy() for p in params])
        if critic is not None and a.critic_lambda < 0.0:  # (TD(lambda) reads every step's from the window)
            start_obs, start_height = _start_observation(rollout)
        tape = rollout.record()
        t_forward = time.time()
        seeds = {}
        if critic is not None:  # the actor's loss also takes -gamma^T V(end) of the environments still flying
            seeds, alive, end_value = _value_seeds(critic, rollout, discount * float(it > a.critic_warmup))
        tape.backward(loss=rollout.loss, grads=seeds or None)
        grads = rollout.parameter_grads()
        window_return = rollout.terms.numpy().sum(axis=1)
        alive_return = _alive_return(rollout) if a.selection_key == "alive_return" else float("nan")
        tape.zero()
        if critic is not None and a.critic_lambda >= 0.0:
            obs, height, targets = _step_targets(critic, rollout, a.gamma, a.critic_lambda)
            critic_loss = critic.fit(obs, height, targets, a.critic_epochs)
        elif critic is not None:
            targets = torch.as_tensor(window_return, device=critic.device) \
                + discount * alive.double() * torch.nan_to_num(end_value)
            critic_loss = critic.fit(start_obs, start_height, targets, a.critic_epochs)
        grad_norm = float(np.sqrt(sum(float((g.astype(np.float64) ** 2).sum()) for g in grads)))
        finite = np.isfinite(grad_norm)
        if finite:
            scale = min(1.0, cfg.apg.max_grad_norm / (grad_norm + 1e-12))
            for p, g in zip(params, grads, strict=True):
                p.grad = torch.from_numpy(g * scale)
            optimizer.step()
            optimizer.zero_grad()
        with torch.no_grad():
            for m, p in zip(average, params, strict=True):
                m.mul_(cfg.apg.ema_decay).add_(p.detach(), alpha=1.0 - cfg.apg.ema_decay)
        progress = max(it / total, (time.time() - t0) / a.time_limit_s if a.time_limit_s > 0 else 0.0)
        for group in optimizer.param_groups:  # the linear decay (`apg.final_lr_fraction`)
            group["lr"] = a.learning_rate * (1.0 - (1.0 - a.final_lr_fraction) * min(progress, 1.0))
        running += window_return
        window_progress = p_task
        if curriculum is not None:  # the episodes drawn from here on (the next resets) at the new progress
            p_task = _task_progress(curriculum, progress)
            rollout.set_task(task_params(curriculum, p_task))
        done = rollout.advance()
        episode_returns.extend(running[done].tolist())
        running[done] = 0.0
        wall = time.time() - t0
        history.append({"iteration": it, "wall_s": round(wall, 3), "env_steps": it * cfg.steps_per_iteration,
                        "progress": window_progress,
                        "collect_s": t_forward - t_start, "learn_s": time.time() - t_forward,
                        "window_return": float(window_return.mean()), "alive_return": alive_return,
                        "grad_norm": grad_norm,
                        "grad_finite": int(finite), "episodes_done": int(done.sum()), "critic_loss": critic_loss,
                        "episode_return": float(np.mean(episode_returns[-100:])) if episode_returns else float("nan")})
        if not quiet and (it % print_every == 0 or it == 1):
            h = history[-1]
            print(f"it {it:5d}/{total} | window return {h['window_return']:7.3f} | grad norm {grad_norm:9.3g} | "
                  f"episodes {len(episode_returns):5d} (mean return of the last 100: {h['episode_return']:.2f}) | "
                  f"{wall:6.1f} s", flush=True)
        stop = _out_of_time(a.time_limit_s, wall, time.time() - t_start)
        if it % cfg.save_interval == 0 or it == total or stop:
            load_parameters(actor, [m.numpy() for m in average])
            _save(actor, meta, run_dir, it)
        if best is not None:
            best.offer(history, average, actor, meta, run_dir, it)
        if stop:
            break
    wall = time.time() - t0
    write_curves(run_dir, history, CURVE_KEYS)
    if best is not None and best.iteration:  # the run's policy is its best (`run_policy`)
        load_parameters(actor, best.params)
    export_actor(actor, run_dir)
    return APGResult(run_dir, it, wall, it * cfg.steps_per_iteration, history)


class BestWindows:
    """`policy_selection = 'best'` for APG and SHAC: the averaged policy scored by the mean window return of the last
    `window` iterations (the differentiable model's own measure; no evaluation episode is spent), saved as
    `model_best.pt` whenever the score beats the best so far, as PPO's `BestPolicy` does with its episode reward."""

    def __init__(self, window: int, curriculum: bool = False, key: str = "window_return"):
        """`curriculum`: score only windows on its hard end (progress 1), as PPO's selection does; `key`: the
        history's column scored (`SELECTION_KEYS`)."""
        self.window, self.score, self.iteration, self.params = int(window), -np.inf, 0, None
        self.curriculum, self.key = bool(curriculum), key

    def offer(self, history: list[dict], average, actor, meta: dict, run_dir: pathlib.Path, it: int) -> None:
        score = window_score(history, self.window, self.key, curriculum=self.curriculum)
        if score is None or score <= self.score:
            return
        self.score, self.iteration, self.params = score, it, [m.numpy().copy() for m in average]
        load_parameters(actor, self.params)
        selection = {"iteration": it, "score": score, "window": self.window, "key": self.key}
        _save(actor, dict(meta, selection=selection), run_dir, it, path=run_dir / BEST)


def _alive_return(rollout: PolicyRollout) -> float:
    """The window's mean over environments of the reward up to each one's crash: sum_t r_t * alive_(t+1) (one host
    read; the per-step arrays are summed on the device)."""
    rewards = torch.stack([_view(r) for r in rollout.rewards])
    alive = torch.stack([_view(x) for x in rollout.alive[1:]])
    return float((rewards * alive).sum(dim=0).mean())


def _out_of_time(limit_s: float, wall_s: float, window_s: float) -> bool:
    """Whether a run with a time limit (`limit_s` > 0) stops after this window: another at this one's pace would end
    past the limit (so the training time stays within it, windows of steady pace assumed)."""
    return limit_s > 0 and wall_s + window_s > limit_s


def _task_progress(curriculum: CurriculumConfig | None, fraction: float) -> float:
    """The curriculum's p after `fraction` of the run (of its iterations, or of its time limit where that is further
    on): PPO's schedule (`curriculum.progress`, with the run as one unit); 1 without a curriculum."""
    return 1.0 if curriculum is None else curriculum_progress(curriculum, fraction, 1)


def _view(a: wp.array) -> torch.Tensor:
    """A torch tensor on `a`'s memory, off autograd (the window's values read in place)."""
    return wp.to_torch(a, requires_grad=False)


def _value_seeds(critic: Critic, rollout: PolicyRollout, weight: float) -> tuple[dict, torch.Tensor, torch.Tensor]:
    """The adjoints that add -weight/N sum(alive V(o_T, h_T)) to the tape's loss, at the window's end observation
    and height; with the environments still flying (`alive`) and the critic's values there (torch, on the device:
    nothing leaves it)."""
    n, T = rollout.cfg.num_envs, rollout.cfg.horizon
    end_pos = rollout.body[T]["pos_w"]
    alive = _view(rollout.alive[T]) > 0.0
    value, d_obs, d_height = critic.value_and_grad(_view(rollout.obs_end), _view(end_pos)[:, 2])
    w = (-weight / n) * alive.float()
    zero = torch.zeros_like(w)
    seeds = {rollout.obs_end: wp.from_torch((w[:, None] * d_obs).contiguous()),
             end_pos: wp.from_torch(torch.stack([zero, zero, w * d_height], dim=1).contiguous(), dtype=wp.vec3)}
    return seeds, alive, value


def _step_targets(critic: Critic, rollout: PolicyRollout, gamma: float, lam: float):
    """Every step's critic input (the policy's observation and the height at steps 0..T-1) and TD(lambda) target, for
    the states the drone reached before any crash (torch, on the rollout's device: the window's arrays are viewed in
    place)."""
    T = rollout.cfg.horizon
    obs = torch.stack([_view(o) for o in rollout.obs[:T]])  # (T, N, 12)
    height = torch.stack([_view(rollout.body[t]["pos_w"])[:, 2] for t in range(T + 1)])  # (T + 1, N)
    nxt = torch.cat([obs[1:], _view(rollout.obs_end)[None]])  # the observation of state t + 1
    n = obs.shape[1]
    values = critic.value(nxt.reshape(T * n, -1), height[1:].reshape(-1))
    rewards = torch.stack([_view(r) for r in rollout.rewards])
    alive = torch.stack([_view(a) for a in rollout.alive[1:]])
    targets = lambda_returns(rewards, alive, torch.nan_to_num(values.reshape(T, n)), gamma, lam)
    flying = torch.cat([torch.ones_like(alive[:1]), alive[:-1]]).reshape(-1) > 0  # states before any crash
    return obs.reshape(T * n, -1)[flying], height[:T].reshape(-1)[flying], targets.reshape(-1)[flying]


def _start_observation(rollout: PolicyRollout) -> tuple[torch.Tensor, torch.Tensor]:
    """The policy's observation and the height at the window's start (a forward pass off the tape computes them)."""
    rollout.observe(0)
    launch_compute_policy_obs(rollout.body[0], rollout.cue[0], rollout.obs[0])
    return _view(rollout.obs[0]).clone(), _view(rollout.body[0]["pos_w"])[:, 2].clone()


def _save(actor, meta: dict, run_dir: pathlib.Path, iteration: int, path: pathlib.Path | None = None) -> None:
    """A checkpoint in PPO's format, as far as the evaluation reads it (the actor and the record); `path` default
    `model_<iteration>.pt`."""
    atomic_torch_save({"actor_state_dict": actor.state_dict(), "iter": iteration,
                       "infos": {"newton_servo": dict(meta, iteration=iteration)}},
                      path or run_dir / f"model_{iteration}.pt")
