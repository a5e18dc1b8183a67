"""rsl-rl's `OnPolicyRunner` with what a servo study needs around its loop.

Added to rsl-rl's loop: the curriculum applied at the start of every iteration (and logged), episode
statistics taken from the environment's device-side accumulators (no per-step host sync), atomic
checkpoints that carry the curriculum progress and the run's config, a one-line progress report, and a
stop flag checked between iterations. The rollout is rsl-rl's; the update is rsl-rl's PPO, replayed as
one CUDA graph on a single GPU (`newton_servo.ppo_graph.GraphedPPO`).
"""

from __future__ import annotations

import math
import os
import time

import torch

from rsl_rl.runners import OnPolicyRunner

from newton_servo.curriculum import CurriculumConfig, progress, task_params
from newton_servo.runio import atomic_torch_save, write_curves


def dist_info() -> tuple[int, int, int]:
    """(world size, global rank, local rank) from torchrun's environment variables."""
    return int(os.getenv("WORLD_SIZE", "1")), int(os.getenv("RANK", "0")), int(os.getenv("LOCAL_RANK", "0"))


class ServoRunner(OnPolicyRunner):
    """On-policy PPO runner over a `ServoEnv`.

    Under `torchrun` every rank runs its own environments (on `cuda:<LOCAL_RANK>`, or on the CPU with the
    gloo backend) and rsl-rl averages the gradients; only rank 0 writes logs and checkpoints.
    """

    def __init__(self, env, train_cfg: dict, log_dir: str | None, device: str, curriculum: CurriculumConfig,
                 total_iterations: int, meta: dict, print_every: int = 1):
        super().__init__(env, train_cfg, log_dir=log_dir, device=device)
        self.curriculum = curriculum
        self.total_iterations = int(total_iterations)
        self.meta = meta  # saved into every checkpoint under infos["newton_servo"]
        self.print_every = max(1, int(print_every))
        self.history: list[dict] = []
        self.stop_requested = False
        self.iteration_hooks: list = []  # hook(runner, iteration) after every iteration
        self.train_wall_s = 0.0

    def _configure_multi_gpu(self) -> None:
        """rsl-rl's multi-GPU set-up, with gloo for CPU ranks (rsl-rl itself only knows NCCL on CUDA)."""
        self.gpu_world_size, self.gpu_global_rank, self.gpu_local_rank = dist_info()
        self.is_distributed = self.gpu_world_size > 1
        if not self.is_distributed:
            self.cfg["multi_gpu"] = None
            return
        self.cfg["multi_gpu"] = {"global_rank": self.gpu_global_rank, "local_rank": self.gpu_local_rank,
                                 "world_size": self.gpu_world_size}
        cuda = str(self.device).startswith("cuda")
        if cuda and self.device != f"cuda:{self.gpu_local_rank}":
            raise ValueError(f"device '{self.device}' does not match local rank {self.gpu_local_rank}")
        if not torch.distributed.is_initialized():
            torch.distributed.init_process_group(backend="nccl" if cuda else "gloo", rank=self.gpu_global_rank,
                                                 world_size=self.gpu_world_size)
        if cuda:
            torch.cuda.set_device(self.gpu_local_rank)

    def save(self, path: str, infos: dict | None = None) -> None:
        """Atomic save (write, then rename), with the curriculum progress and the run's config; rank 0 only."""
        if self.gpu_global_rank != 0:
            return
        saved = self.alg.save()
        saved["iter"] = self.current_learning_iteration
        saved["infos"] = {"newton_servo": {**self.meta, "curriculum_progress": self.progress(self.current_learning_iteration)},
                          **(infos or {})}
        atomic_torch_save(saved, path)
        write_curves(os.path.dirname(path), self.history)

    def progress(self, iteration: int) -> float:
        return progress(self.curriculum, iteration, self.total_iterations)

    def learn(self, num_learning_iterations: int | None = None, init_at_random_ep_len: bool = False) -> None:
        """Train from `current_learning_iteration` (completed iterations) up to `total_iterations`."""
        env, alg, cfg = self.env, self.alg, self.cfg
        log_dir = self.logger.log_dir if self.gpu_global_rank == 0 else None
        self.logger.init_logging_writer()
        writer = self.logger.writer
        start = self.current_learning_iteration
        total = self.total_iterations if num_learning_iterations is None else start + num_learning_iterations
        obs = env.get_observations().to(self.device)
        alg.train_mode()
        if self.is_distributed:
            alg.broadcast_parameters()  # every rank starts from rank 0's weights
        steps_per_it = cfg["num_steps_per_env"] * env.num_envs * self.gpu_world_size
        log_view = env.log_tensor  # every value of extras["log"] in one device tensor, updated in place
        has_episodes = log_view[-1:]  # 1 once some episode has finished: the other values are defined
        log_acc = torch.zeros_like(log_view)
        t_start = time.time()
        for it in range(start, total):
            t0 = time.time()
            p = self.progress(it)
            params = task_params(self.curriculum, p)
            env.set_task_params(params)
            with torch.inference_mode():
                log_acc.zero_()
                for _ in range(cfg["num_steps_per_env"]):
                    actions = alg.act(obs)
                    obs, rewards, dones, extras = env.step(actions.to(env.device))
                    obs, rewards, dones = obs.to(self.device), rewards.to(self.device), dones.to(self.device)
                    alg.process_env_step(obs, rewards, dones, extras)
                    log_acc.addcmul_(log_view, has_episodes)  # one kernel; the last entry counts the steps
                t1 = time.time()
                alg.compute_returns(obs)
            loss = alg.update()
            t2 = time.time()
            self.current_learning_iteration = it + 1
            logs = episode_means(env.log_keys, log_acc.tolist(), cfg["num_steps_per_env"])
            had_episodes = logs[env.log_keys[-1]] > 0  # before the first episode ends the values are NaN
            if any(not math.isfinite(v) for v in loss.values()) or (
                    had_episodes and any(not math.isfinite(v) for v in logs.values())):
                raise FloatingPointError(f"non-finite training statistics at iteration {it}: {logs} {loss}")
            row = {
                "iteration": it + 1,
                "env_steps": (it + 1) * steps_per_it,
                "progress": p,
                "steps_per_s": steps_per_it / max(t2 - t0, 1e-9),
                "collect_s": t1 - t0,
                "learn_s": t2 - t1,
                "learning_rate": alg.learning_rate,
                "action_std": float(alg.get_policy().output_std.detach().mean()),
                **{f"Loss/{k}": v for k, v in loss.items()},
                **logs,
            }
            self.history.append(row)
            if writer is not None:
                for k, v in logs.items():
                    if had_episodes or k == env.log_keys[-1]:  # no point rather than a false 0
                        writer.add_scalar(k, v, it)
                for k, v in loss.items():
                    writer.add_scalar(f"Loss/{k}", v, it)
                writer.add_scalar("Loss/learning_rate", alg.learning_rate, it)
                writer.add_scalar("Policy/mean_std", row["action_std"], it)
                writer.add_scalar("Perf/total_fps", row["steps_per_s"], it)
                writer.add_scalar("Perf/collection_time", row["collect_s"], it)
                writer.add_scalar("Perf/learning_time", row["learn_s"], it)
                if had_episodes:
                    writer.add_scalar("Train/mean_reward", logs["Episode_Reward/total"], it)
                    writer.add_scalar("Train/mean_episode_length", logs["Metrics/episode_length"], it)
                writer.add_scalar("Curriculum/progress", p, it)
                for name in ("target_max_depth_m", "target_max_lateral_m", "target_max_vertical_m",
                             "action_limit", "moment_scale_nm", "smoothing_alpha"):
                    writer.add_scalar(f"Curriculum/{name}", getattr(params, name), it)
            done = it + 1 - start
            if self.gpu_global_rank == 0 and (done % self.print_every == 0 or it + 1 == total):
                self._print(row, total, (time.time() - t_start) / done * (total - it - 1))
            for hook in self.iteration_hooks:
                hook(self, it + 1)
            if log_dir is not None and ((it + 1) % cfg["save_interval"] == 0 or it + 1 == total or self.stop_requested):
                self.save(os.path.join(log_dir, f"model_{it + 1}.pt"))
            if self.stop_requested:
                print(f"[newton-servo] stopping after iteration {it + 1} as asked; resume with --resume")
                break
        if writer is not None:
            writer.flush()

    def _print(self, row: dict, total: int, eta_s: float) -> None:
        m, s = divmod(int(eta_s), 60)
        print(
            f"it {row['iteration']:>5}/{total} | {row['steps_per_s']:>9,.0f} steps/s | "
            f"reward {row.get('Episode_Reward/total', 0.0):7.2f} | len {row.get('Metrics/episode_length', 0.0):5.1f} | "
            f"success {row.get('Metrics/success', 0.0):.3f} | survival {row.get('Metrics/survival', 0.0):.2f} | "
            f"p {row['progress']:.2f} | ETA {m}:{s:02d}",
            flush=True,
        )


def episode_means(keys: tuple[str, ...], sums: list[float], num_steps: int) -> dict[str, float]:
    """An iteration's episode statistics from sums over the steps that had finished episodes (the last key counts
    them): NaN (not 0) before the first episode ends, and the last key becomes the fraction of such steps."""
    n = sums[-1]
    logs = {k: (v / n if n > 0 else float("nan")) for k, v in zip(keys[:-1], sums[:-1])}
    logs[keys[-1]] = n / num_steps
    return logs
