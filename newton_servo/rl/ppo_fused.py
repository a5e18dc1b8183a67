"""The PPO mini-batch step with its losses in two Warp kernels (`ppo.fused_losses`, issue 30).

rsl-rl's mini-batch step spends most of its launches on element-wise chains: the Gaussian's log probability, the
ratio, the clipped surrogate, the clipped value loss, the entropy, the KL and the adaptive learning rate. On one
H200 the fused step launches 81 kernels a mini-batch against 209 (4,174 -> 1,615 an update of the main job's recipe,
`results/gpu_h200_2026-12-25_fused/`). `FusedLosses` runs the actor's and critic's layers
as torch does, then `newton_servo.kernels.ppo_loss` for everything between their outputs and the gradients handed to
autograd (`torch.autograd.backward` from the action mean, the value and the standard deviation), then rsl-rl's
clipping and Adam step. The observations' latents are formed once per update (their normaliser changes only after
it). Same mathematics as rsl-rl's update, not the same kernels: equal to float32 rounding (tested against it).
"""

from __future__ import annotations

import torch
import warp as wp
from rsl_rl.models import MLPModel
from rsl_rl.modules.distribution import GaussianDistribution

from newton_servo.kernels.ppo_loss import TERM_COLUMNS, launch_evaluate_ppo_terms, launch_finish_ppo_losses


def fused_losses_supported(alg) -> bool:
    """Whether the fused step covers this PPO's models: rsl-rl's `MLPModel` itself for both (not a CNN or recurrent
    subclass, whose latent changes with the weights: the fused step forms the latents once per update), the actor
    with rsl-rl's state-independent Gaussian."""
    dist = getattr(alg.actor, "distribution", None)
    return type(alg.actor) is MLPModel and type(alg.critic) is MLPModel and type(dist) is GaussianDistribution


def _std(dist: GaussianDistribution) -> torch.Tensor:
    """The distribution's standard deviation from its parameter, as `GaussianDistribution.update` forms it."""
    if dist.std_type == "scalar":
        return dist.std_param.clamp(dist.std_range[0], dist.std_range[1])
    return torch.exp(dist.log_std_param.clamp(dist.log_std_range[0], dist.log_std_range[1]))


def _wp(t: torch.Tensor) -> wp.array:
    """A Warp view of the tensor's memory (a 0-d tensor as one element)."""
    return wp.from_torch(t.detach().view(1) if t.dim() == 0 else t.detach())


class FusedLosses:
    """The fixed buffers of the fused step of one PPO (one mini-batch size) and the step itself."""

    def __init__(self, alg, mini_batch: int, num_actions: int):
        wp.init()  # from_torch needs Warp's runtime (a no-op once the environment started it)
        dev = alg.device
        self.alg = alg
        self.terms = torch.zeros(mini_batch, TERM_COLUMNS + num_actions, device=dev)
        self.term_sums = torch.zeros(TERM_COLUMNS + num_actions, device=dev)
        self.d_mean = torch.zeros(mini_batch, num_actions, device=dev)
        self.d_values = torch.zeros(mini_batch, 1, device=dev)
        self.d_std = torch.zeros(num_actions, device=dev)
        self.losses = torch.zeros(5, device=dev)
        """The last mini-batch's [loss, value loss, surrogate, entropy, KL]."""

    def latents(self, observations) -> tuple[torch.Tensor, torch.Tensor]:
        """The actor's and the critic's inputs of every gathered sample (once per update)."""
        return self.alg.actor.get_latent(observations), self.alg.critic.get_latent(observations)

    def step(self, actor_latent, critic_latent, actions, values_old, returns, old_log_prob, advantages, old_params,
             entropy_coef: torch.Tensor, lr: torch.Tensor, loss_sums: torch.Tensor, point_optimizer_at_lr) -> None:
        """One mini-batch: the losses and gradients, the learning rate's adaptive step (in `lr`; then
        `point_optimizer_at_lr()`), the clipped gradients' Adam step, and (value, surrogate, entropy) added to
        `loss_sums`. On CUDA inside `torch_stream_for_warp` (the kernels go to Warp's current stream)."""
        alg = self.alg
        mean = alg.actor.mlp(actor_latent)
        std = _std(alg.actor.distribution)
        values = alg.critic.mlp(critic_latent)
        old_mean, old_std = old_params
        launch_evaluate_ppo_terms(
            _wp(mean), _wp(std), _wp(values), _wp(actions), _wp(old_log_prob), _wp(advantages), _wp(values_old),
            _wp(returns), _wp(old_mean), _wp(old_std), alg.clip_param, alg.use_clipped_value_loss,
            alg.value_loss_coef, _wp(self.terms), _wp(self.d_mean), _wp(self.d_values))
        torch.sum(self.terms, dim=0, out=self.term_sums)
        adaptive = alg.desired_kl is not None and alg.schedule == "adaptive"
        launch_finish_ppo_losses(
            _wp(self.term_sums), _wp(std), _wp(entropy_coef), alg.value_loss_coef, mean.shape[0],
            alg.desired_kl if adaptive else 0.0, adaptive, _wp(lr), _wp(loss_sums), _wp(self.d_std),
            _wp(self.losses))
        if adaptive:
            point_optimizer_at_lr()
        alg.optimizer.zero_grad()
        outputs, grads = [mean, values], [self.d_mean, self.d_values]
        if std.requires_grad:  # a learned standard deviation
            outputs.append(std)
            grads.append(self.d_std)
        torch.autograd.backward(outputs, grads)
        torch.nn.utils.clip_grad_norm_(alg.actor.parameters(), alg.max_grad_norm)
        torch.nn.utils.clip_grad_norm_(alg.critic.parameters(), alg.max_grad_norm)
        alg.optimizer.step()
