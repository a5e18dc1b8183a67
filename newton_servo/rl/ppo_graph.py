"""rsl-rl's PPO with its whole update (every epoch and mini-batch) replayed as one CUDA graph.

rsl-rl's update is launch-bound for the small networks of this task: each mini-batch step is a few
hundred tiny kernels plus host synchronisations (the adaptive learning rate compares the KL on the host,
every loss is read back with `.item()`), about 10 ms on an H100 whatever the batch. `GraphedPPO` keeps
rsl-rl's mathematics and its storage, and changes only how the update runs on CUDA:

- the learning rate is a device tensor that the adaptive-KL rule updates on the device (same rule:
  divide by 1.5 above 2 x desired KL, multiply by 1.5 below half of it, within [1e-5, 1e-2]), read by a
  capturable Adam;
- the losses are summed on the device and read back once per update;
- the mini-batch permutation is drawn outside the graph into a fixed buffer (one per update, the same
  for every epoch, as rsl-rl's generator);
- the first update runs eagerly on a side stream (CUDA graph warm-up), the second is captured, and every
  later one is a single `graph.replay()`;
- fewer kernels: each sample is gathered once per update (one index a storage tensor with the whole permutation;
  a mini-batch is then a slice of it: the same samples in the same order as per-mini-batch gathers), and Adam is
  torch's fused kernel (two launches a step for all parameters, where the multi-tensor one takes about fifteen).
  Measured on one H100 (2026-12-22, `results/gpu_h100_2026-12-22_update/`): the update 19.7 ms against 22.6 ms,
  the iteration at 4,096 environments 20.4 against 23.3 ms. The mini-batch losses through `torch.compile` ran the
  update in 15.1 ms, but their captured replay did not give the eager update's losses and compiling took ~2 s at
  the first update even from TorchInductor's cache (the main job's 407 updates gained nothing): not used.
- the losses in two Warp kernels (`fused_losses`, on by default where it covers the configuration, on a CPU too:
  `newton_servo.rl.ppo_fused`): 1,615 kernels an update against 4,174, the iteration at 4,096 environments 16.8 ms
  against 21.1 ms on one H200 (2026-12-25).

On a CPU the update is the graph's body run eagerly with the fused losses. With `fused_losses` off on a CPU, under
torchrun, or with anything the graph does not cover (recurrent models, RND, symmetry, mixed precision,
per-mini-batch advantage normalisation, an optimiser other than Adam) it is rsl-rl's `PPO.update`, with one change
that leaves every number as it was: rsl-rl's generator draws one permutation per update and gathers each mini-batch
from the storage again in every epoch; `gathered_once` gathers the mini-batches in the first epoch and hands the same
ones to the later epochs (on the 2-core CPU about a tenth to a quarter of the update at 1,024 environments).
`tests/rl/test_ppo_graph.py` checks that the update body and the fused losses give rsl-rl's result, and that the
eager update is rsl-rl's bit for bit.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import nullcontext
from functools import partial
from itertools import chain

import torch
from rsl_rl.algorithms import PPO
from rsl_rl.storage import RolloutStorage
from torch import nn

from newton_servo.rl.ppo_fused import FusedLosses, fused_losses_supported
from newton_servo.rl.warp_streams import torch_stream_for_warp, warp_joins_capture


def gathered_once(storage: RolloutStorage, num_mini_batches: int,
                  num_epochs: int = 8) -> Iterator[RolloutStorage.Batch]:
    """rsl-rl's `mini_batch_generator` with each mini-batch gathered once: its one permutation (one `randperm`, as
    rsl-rl's) split into `num_mini_batches`, the same batches in every one of `num_epochs`. For updates that do not
    change a batch they are handed (no symmetry augmentation, no per-mini-batch advantage normalisation)."""
    batches = list(RolloutStorage.mini_batch_generator(storage, num_mini_batches, 1))
    for _ in range(num_epochs):
        yield from batches


class GraphedPPO(PPO):
    """PPO whose update is one CUDA graph on a single GPU; rsl-rl's PPO everywhere else, or on a CPU with
    `compile_update` the same update body as the graph's, its mini-batch losses compiled by `torch.compile`."""

    def __init__(self, *args, graph_update: bool = True, compile_update: bool = False, fused_losses: bool = False,
                 optimizer: str = "adam", **kwargs):
        super().__init__(*args, optimizer=optimizer, **kwargs)
        cuda = str(self.device).startswith("cuda")
        self.graph_update = bool(graph_update) and self.graph_supported(optimizer) and cuda
        if compile_update and cuda:
            raise ValueError("ppo.compile_update is for a CPU update: on CUDA the compiled losses' graph replay did "
                             "not match the eager update (README, 'Training in seconds')")
        if compile_update and not self.graph_supported(optimizer):
            raise ValueError("ppo.compile_update covers the MLP actor and critic with Adam and nothing else "
                             "(no recurrent models, RND, symmetry, mixed precision or torchrun)")
        self.compile_update = bool(compile_update)
        self.fused_losses = (bool(fused_losses) and not compile_update and self.graph_supported(optimizer)
                             and fused_losses_supported(self))
        """`fused_losses` where the fused step covers the configuration (MLP models with rsl-rl's state-independent
        Gaussian, Adam, one process, none of RND, symmetry, mixed precision, per-mini-batch advantage normalisation or
        `compile_update`); elsewhere rsl-rl's update."""
        self._fused: FusedLosses | None = None
        self._graph: torch.cuda.CUDAGraph | None = None
        self._warmed_up = False
        self._lr = torch.tensor(float(self.learning_rate), dtype=torch.float32, device=self.device)
        self._entropy_coef: torch.Tensor | None = None
        """The entropy bonus's weight as a device tensor once `set_entropy_coef` changes it (an annealed bonus: the
        captured update reads it), or from the start with `fused_losses`; None: the constant `entropy_coef`."""
        if self.fused_losses:
            self._entropy_coef = torch.tensor(float(self.entropy_coef), dtype=torch.float32, device=self.device)
        if self.graph_update:
            self.optimizer = torch.optim.Adam(chain(self.actor.parameters(), self.critic.parameters()), lr=self._lr,
                                              capturable=True, fused=True)
        elif self.compile_update:
            self.mini_batch_losses = torch.compile(self.mini_batch_losses, dynamic=False)
        elif self.symmetry is None and not self.normalize_advantage_per_mini_batch:  # rsl-rl's eager update
            self.storage.mini_batch_generator = partial(gathered_once, self.storage)

    def graph_supported(self, optimizer: str) -> bool:
        """Whether this configuration is one the captured update covers."""
        return (optimizer == "adam" and not self.is_multi_gpu and self.rnd is None and self.symmetry is None
                and not self.actor.is_recurrent and not self.critic.is_recurrent
                and not self.normalize_advantage_per_mini_batch and not self.use_mixed_precision)

    # -- the update -----------------------------------------------------------------------------------

    def update(self) -> dict[str, float]:
        if self.fused_losses and not self.graph_update:  # the graph's body, eagerly, with the fused losses
            self.stage_inputs(torch.randperm(self._batch_size(), device=self.device))  # rsl-rl's one draw
            with torch_stream_for_warp(self.device):
                self.update_body()
            return self.finish_update()
        if self.compile_update:  # on a CPU: the graph's body, eagerly, with the compiled losses
            self.stage_inputs(torch.randperm(self._batch_size(), device=self.device))  # rsl-rl's one draw
            try:
                self.update_body()
            except Exception as exc:
                if self._warmed_up:
                    raise
                raise RuntimeError(f"compiling the PPO update failed ({type(exc).__name__}: {exc}); train without "
                                   "it: --set ppo.compile_update=false") from exc
            self._warmed_up = True
            return self.finish_update()
        if not self.graph_update:
            return super().update()
        self.stage_inputs(torch.randperm(self._batch_size(), device=self.device))
        if self._graph is not None:
            self._graph.replay()
        elif not self._warmed_up:  # warm-up: eager, on a side stream, a real update
            side = torch.cuda.Stream(device=self.device)
            side.wait_stream(torch.cuda.current_stream(self.device))
            with torch.cuda.stream(side), torch_stream_for_warp(self.device):
                self.update_body()
            torch.cuda.current_stream(self.device).wait_stream(side)
        else:
            torch.cuda.synchronize(self.device)
            graph = torch.cuda.CUDAGraph()
            try:
                with torch.cuda.graph(graph), \
                        warp_joins_capture(self.device) if self.fused_losses else nullcontext():
                    self.update_body()
            except RuntimeError as exc:
                raise RuntimeError(f"capturing the PPO update as a CUDA graph failed ({exc}); train without it: "
                                   "--set ppo.cuda_graph_update=false") from exc
            graph.replay()  # capturing records without running
            self._graph = graph
        self._warmed_up = True
        return self.finish_update()

    def _batch_size(self) -> int:
        st = self.storage
        return st.num_envs * st.num_transitions_per_env // self.num_mini_batches * self.num_mini_batches

    def stage_inputs(self, perm: torch.Tensor) -> None:
        """Copy what changes between updates into the fixed buffers the graph reads: the permutation and the
        advantages (rsl-rl's `compute_returns` assigns a new advantage tensor every iteration)."""
        self._prepare_static()
        self._perm.copy_(perm)
        self._adv.copy_(self.storage.advantages)

    def _prepare_static(self) -> None:
        """The flattened views of the storage and the fixed buffers the graph reads (once)."""
        if getattr(self, "_perm", None) is not None:
            return
        st = self.storage
        batch = st.num_envs * st.num_transitions_per_env
        self._mb = batch // self.num_mini_batches
        self._perm = torch.zeros(self.num_mini_batches * self._mb, dtype=torch.long, device=self.device)
        self._sums = torch.zeros(3, device=self.device)
        self._adv = torch.zeros_like(st.returns)

    def update_body(self) -> None:
        """Every epoch and mini-batch of rsl-rl's PPO update, with no host synchronisation.

        Reads the permutation and the advantages from `self._perm` and `self._adv` (`stage_inputs`), leaves the summed
        (value, surrogate, entropy) losses in `self._sums`; the learning rate lives in `self._lr` (the optimiser's lr
        on CUDA).
        """
        self._prepare_static()
        st = self.storage
        perm = self._perm  # every sample gathered once, in the permutation's order; a mini-batch is a slice of it
        observations = st.observations.flatten(0, 1)[perm]
        actions = st.actions.flatten(0, 1)[perm]
        values_old = st.values.flatten(0, 1)[perm]
        returns = st.returns.flatten(0, 1)[perm]
        old_log_prob = st.actions_log_prob.flatten(0, 1)[perm]
        advantages = self._adv.flatten(0, 1)[perm]
        old_params = tuple(p.flatten(0, 1)[perm] for p in st.distribution_params)
        self._sums.zero_()
        mb = self._mb
        if self.fused_losses:
            if self._fused is None:
                self._fused = FusedLosses(self, mb, actions.shape[1])
            actor_latent, critic_latent = self._fused.latents(observations)
            for _ in range(self.num_learning_epochs):
                for i in range(self.num_mini_batches):
                    idx = slice(i * mb, (i + 1) * mb)
                    self._fused.step(actor_latent[idx], critic_latent[idx], actions[idx], values_old[idx],
                                     returns[idx], old_log_prob[idx], advantages[idx],
                                     tuple(p[idx] for p in old_params), self._entropy_coef, self._lr, self._sums,
                                     self._set_lr)
            return
        adaptive = self.desired_kl is not None and self.schedule == "adaptive"
        ent = self.entropy_coef if self._entropy_coef is None else self._entropy_coef
        for _ in range(self.num_learning_epochs):
            for i in range(self.num_mini_batches):
                idx = slice(i * mb, (i + 1) * mb)
                loss, value_loss, surrogate_loss, entropy_mean, kl_mean = self.mini_batch_losses(
                    observations[idx], actions[idx], values_old[idx], returns[idx], old_log_prob[idx],
                    advantages[idx], tuple(p[idx] for p in old_params), ent)
                if adaptive:
                    with torch.no_grad():
                        lr = self._lr
                        down = torch.clamp(lr / 1.5, min=1e-5)
                        up = torch.clamp(lr * 1.5, max=1e-2)
                        new_lr = torch.where(kl_mean > self.desired_kl * 2.0, down,
                                             torch.where((kl_mean < self.desired_kl / 2.0) & (kl_mean > 0.0), up, lr))
                        lr.copy_(new_lr)
                        self._set_lr()
                self.optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
                nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
                self.optimizer.step()
                with torch.no_grad():
                    self._sums += torch.stack([value_loss.detach(), surrogate_loss.detach(), entropy_mean.detach()])

    def mini_batch_losses(self, obs, actions, values_old, returns, old_log_prob, advantages, old_params, ent):
        """rsl-rl's PPO losses of one mini-batch: (loss, value loss, surrogate loss, mean entropy, mean KL from the
        rollout's policy, or None without the adaptive schedule); `ent` the entropy bonus's weight."""
        # the actor's forward pass without its sample (torch.normal checks std on the host: no capture)
        self.actor.distribution.update(self.actor.mlp(self.actor.get_latent(obs)))
        log_prob = self.actor.get_output_log_prob(actions)
        values = self.critic(obs)
        kl_mean = None
        if self.desired_kl is not None and self.schedule == "adaptive":
            with torch.no_grad():
                kl_mean = self.actor.get_kl_divergence(old_params, self.actor.output_distribution_params).mean()
        adv = torch.squeeze(advantages)
        ratio = torch.exp(log_prob - torch.squeeze(old_log_prob))
        surrogate = -adv * ratio
        surrogate_clipped = -adv * torch.clamp(ratio, 1.0 - self.clip_param, 1.0 + self.clip_param)
        surrogate_loss = torch.max(surrogate, surrogate_clipped).mean()
        if self.use_clipped_value_loss:
            value_clipped = values_old + (values - values_old).clamp(-self.clip_param, self.clip_param)
            value_loss = torch.max((values - returns).pow(2), (value_clipped - returns).pow(2)).mean()
        else:
            value_loss = (returns - values).pow(2).mean()
        entropy_mean = self.actor.output_entropy.mean()
        loss = surrogate_loss + self.value_loss_coef * value_loss - ent * entropy_mean
        return loss, value_loss, surrogate_loss, entropy_mean, kl_mean

    def set_learning_rate(self, value: float) -> None:
        """The learning rate the next update starts from (the device tensor the captured update reads)."""
        self._lr.fill_(float(value))
        self.learning_rate = float(value)
        self._set_lr()

    def set_entropy_coef(self, value: float) -> None:
        """The entropy bonus's weight of the next update (an annealed bonus); on CUDA a device tensor the captured
        update reads (the graph is rebuilt once, when the tensor first replaces the constant), and a tensor for the
        compiled losses (a changing constant would recompile them)."""
        self.entropy_coef = float(value)
        if self.graph_update or self.compile_update or self.fused_losses:
            if self._entropy_coef is None:
                self._entropy_coef = torch.tensor(float(value), dtype=torch.float32, device=self.device)
                self._graph, self._warmed_up = None, self._warmed_up and self.compile_update
            self._entropy_coef.fill_(float(value))

    @property
    def graph_captured(self) -> bool:
        """Whether the update is replayed as a captured CUDA graph (from the second update on, on one GPU)."""
        return self._graph is not None

    def _set_lr(self) -> None:
        """Point the optimiser at the learning rate: the device tensor itself on CUDA, its value elsewhere."""
        for group in self.optimizer.param_groups:
            group["lr"] = self._lr if self.graph_update else float(self._lr)

    def finish_update(self) -> dict[str, float]:
        """After `update_body`: the mean losses (one read back), the learning rate, normalisers, cleared storage."""
        value, surrogate, entropy = (self._sums / (self.num_learning_epochs * self.num_mini_batches)).tolist()
        self.learning_rate = float(self._lr)
        obs = self.storage.observations.flatten(0, 1)
        self.actor.update_normalization(obs)
        self.critic.update_normalization(obs)
        self.storage.clear()
        return {"value": value, "surrogate": surrogate, "entropy": entropy}

    # -- checkpoints ----------------------------------------------------------------------------------

    def save(self) -> dict:
        """rsl-rl's checkpoint, written device-neutral: a plain learning rate, non-capturable settings and CPU
        step counts, so that a run trained on a GPU resumes on a CPU and the other way round."""
        saved = super().save()
        opt = saved["optimizer_state_dict"]
        opt["param_groups"] = [{**g, "lr": float(g["lr"]), "capturable": False, "foreach": None, "fused": None}
                               for g in opt["param_groups"]]
        opt["state"] = {k: {n: (v.detach().to("cpu", torch.float32) if n == "step" else v) for n, v in s.items()}
                        for k, s in opt["state"].items()}
        return saved

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        """rsl-rl's load; on CUDA the optimiser is made capturable again and the graph is rebuilt on the next
        update (its state tensors are new)."""
        result = super().load(loaded_dict, load_cfg, strict)
        if self.compile_update or (self.fused_losses and not self.graph_update):
            self._lr.fill_(float(self.learning_rate))
            self._set_lr()
        if self.graph_update:
            self._lr.fill_(float(self.learning_rate))
            for group in self.optimizer.param_groups:
                group["capturable"], group["foreach"], group["fused"] = True, None, True
                for p in group["params"]:
                    state = self.optimizer.state.get(p, {})
                    if "step" in state:
                        state["step"] = state["step"].to(p.device, torch.float32)
            self._set_lr()
            self._graph = None
            self._warmed_up = False
        return result
