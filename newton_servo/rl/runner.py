"""rsl-rl's `OnPolicyRunner` with what a servo study needs around its loop.

Added to rsl-rl's loop: the curriculum applied at the start of every iteration (and logged), episode
statistics taken from the environment's device-side accumulators (no per-step host sync), atomic
checkpoints that carry the curriculum progress and the run's config, a one-line progress report, and a
stop flag checked between iterations. The rollout is rsl-rl's loop as one body (`newton_servo.rl.rollout`,
replayed as one CUDA graph where `ppo.cuda_graph_rollout` asks); the update is rsl-rl's PPO, replayed as
one CUDA graph on a single GPU (`newton_servo.rl.ppo_graph.GraphedPPO`). What is recorded of each iteration
is `newton_servo.rl.logger.IterationLog`'s job.
"""

from __future__ import annotations

import os
import time

import torch
from rsl_rl.runners import OnPolicyRunner

from newton_servo.devices import dist_info
from newton_servo.rl.curriculum import CurriculumConfig, progress, task_params
from newton_servo.rl.logger import IterationLog
from newton_servo.rl.rollout import Rollout
from newton_servo.runio import atomic_torch_save, write_curves


class ServoRunner(OnPolicyRunner):
    """On-policy PPO runner over a `ServoEnv`.

    Under `torchrun` every rank runs its own environments (on `cuda:<LOCAL_RANK>`, or on the CPU with the
    gloo backend) and rsl-rl averages the gradients; only rank 0 writes logs and checkpoints. `total_iterations`
    is each rank's (the ranks share the run's budget: `TrainConfig.rank_iterations`), and the curves' `env_steps`
    count every rank's.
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
        self.save_hooks: list = []  # hook(runner, path) after every checkpoint saved (rank 0)
        self.entropy_schedule = None  # iteration -> the entropy bonus's weight of its update (None: constant)
        self.train_wall_s = 0.0
        self.graph_rollout = False  # the collection replayed as one CUDA graph (`newton_servo.rl.rollout`)
        self._logging_ready = False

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

    def save(self, path: str, infos: dict | None = None, selection: dict | None = None) -> None:
        """Atomic save (write, then rename), with the curriculum progress and the run's config (and, for a selected
        policy, why it was selected: `newton_servo.rl.selection`); rank 0 only."""
        if self.gpu_global_rank != 0:
            return
        saved = self.alg.save()
        saved["iter"] = self.current_learning_iteration
        ours = {**self.meta, "curriculum_progress": self.progress(self.current_learning_iteration)}
        if selection is not None:
            ours["selection"] = selection
        saved["infos"] = {"newton_servo": ours, **(infos or {})}
        atomic_torch_save(saved, path)
        write_curves(os.path.dirname(path), self.history)
        for hook in self.save_hooks:
            hook(self, path)

    def prepare_logging(self) -> None:
        """rsl-rl's logging writer (TensorBoard's, or W&B's or Neptune's) and its record of the code's git state, once:
        run set-up, which `train` does before its training clock starts, as it builds the environment before it
        (`learn` does it where nobody has)."""
        if not self._logging_ready:
            self.logger.init_logging_writer()
            self._logging_ready = True

    def progress(self, iteration: int) -> float:
        return progress(self.curriculum, iteration, self.total_iterations)

    def learn(self, num_learning_iterations: int | None = None, init_at_random_ep_len: bool = False) -> None:
        """Train from `current_learning_iteration` (completed iterations) up to `total_iterations`; with
        `init_at_random_ep_len`, from random points of the environments' episodes (`randomize_episode_lengths`)."""
        env, alg, cfg = self.env, self.alg, self.cfg
        if init_at_random_ep_len:
            randomize_episode_lengths(env)
        log_dir = self.logger.log_dir if self.gpu_global_rank == 0 else None
        self.prepare_logging()
        start = self.current_learning_iteration
        total = self.total_iterations if num_learning_iterations is None else start + num_learning_iterations
        obs = env.get_observations().to(self.device)
        alg.train_mode()
        if self.is_distributed:
            alg.broadcast_parameters()  # every rank starts from rank 0's weights
        log = IterationLog(env, self.logger.writer, cfg["num_steps_per_env"],
                           cfg["num_steps_per_env"] * env.num_envs * self.gpu_world_size, self.print_every,
                           self.gpu_global_rank == 0)
        rollout = Rollout(env, alg, log, cfg["num_steps_per_env"], graph=self.graph_rollout, returns=True)
        t_start = time.time()
        for it in range(start, total):
            t0 = time.time()
            p = self.progress(it)
            params = task_params(self.curriculum, p)
            env.set_task_params(params)
            with torch.inference_mode():
                log.begin()
                obs = rollout.collect(obs)  # (with the returns and advantages: `Rollout(returns=True)`)
                t1 = time.time()
            if self.entropy_schedule is not None:
                alg.set_entropy_coef(self.entropy_schedule(it))
            loss = alg.update()
            t2 = time.time()
            self.current_learning_iteration = it + 1
            row = log.row(it, p, (t0, t1, t2), loss, alg)
            self.history.append(row)
            log.write(it, row, loss, params)
            log.report(row, it + 1 - start, total, t_start)
            for hook in self.iteration_hooks:
                hook(self, it + 1)
            if log_dir is not None and ((it + 1) % cfg["save_interval"] == 0 or it + 1 == total or self.stop_requested):
                self.save(os.path.join(log_dir, f"model_{it + 1}.pt"))
            if self.stop_requested:
                print(f"[newton-servo] stopping after iteration {it + 1} as asked; resume with --resume")
                break
        if self.logger.writer is not None:
            self.logger.writer.flush()


def randomize_episode_lengths(env) -> None:
    """Put every environment at a random step of its episode, uniform in [0, max_episode_length) (torch's RNG), so
    that time-outs, and the resets after them, spread over the episode length instead of coming all at once."""
    env.episode_length_buf = torch.randint_like(env.episode_length_buf, high=int(env.max_episode_length))
