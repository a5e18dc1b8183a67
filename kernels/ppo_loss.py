"""rsl-rl's PPO mini-batch loss in two kernels (issue 30): what the update's element-wise chains (the Gaussian's log
probability, the ratio, the clipped surrogate, the clipped value loss, the entropy, the KL and the adaptive learning
rate: on one H200 about 130 of torch's launches a mini-batch) compute, with their gradients.

`evaluate_ppo_terms` gives each sample's value-loss, surrogate and KL terms and the loss's gradient with respect to the
action mean, the value and the (state-independent) standard deviation, the mini-batch mean folded in; a sum over the
samples (one reduction) then feeds `finish_ppo_losses`, one thread that forms the losses, the entropy and its
gradient, steps the adaptive learning rate and adds the mini-batch's losses to the update's sums. The formulas are
torch's (`Normal.log_prob`, `Normal.entropy`, `kl_normal_normal`) and rsl-rl's (`PPO.update`), and the gradients are
autograd's through them, ties included: `torch.max` of two equal values sends half the gradient to each, `clamp` passes
it at its bounds.
"""

from __future__ import annotations

import math

import warp as wp

HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
TERM_COLUMNS = 3
"""Per-sample terms before the standard deviation's gradient: value loss, surrogate, KL."""


@wp.func
def clamp_passes(x: float, lo: float, hi: float) -> float:
    """1 where `clamp(x, lo, hi)` passes the gradient (bounds included), else 0."""
    if x >= lo and x <= hi:
        return 1.0
    return 0.0


@wp.func
def max_grads(a: float, b: float):
    """The shares of the gradient of `torch.max(a, b)` that go to a and to b (half each on a tie)."""
    if a > b:
        return 1.0, 0.0
    if a < b:
        return 0.0, 1.0
    return 0.5, 0.5


@wp.kernel
def evaluate_ppo_terms(
    mean: wp.array2d[wp.float32],
    std: wp.array[wp.float32],
    values: wp.array2d[wp.float32],
    actions: wp.array2d[wp.float32],
    old_log_prob: wp.array2d[wp.float32],
    advantages: wp.array2d[wp.float32],
    values_old: wp.array2d[wp.float32],
    returns: wp.array2d[wp.float32],
    old_mean: wp.array2d[wp.float32],
    old_std: wp.array2d[wp.float32],
    clip: float,
    clipped_value_loss: int,
    value_loss_coef: float,
    # outputs
    terms: wp.array2d[wp.float32],
    d_mean: wp.array2d[wp.float32],
    d_values: wp.array2d[wp.float32],
):
    """Sample i's terms [value loss, surrogate, KL(old || new), dL/dstd_j ...] (row i of `terms`) and dL/dmean_i,
    dL/dvalue_i of L = surrogate + value_loss_coef * value loss, both means over the mini-batch's samples."""
    i = wp.tid()
    n = mean.shape[0]
    inv_n = 1.0 / float(n)
    acts = mean.shape[1]
    log_prob = float(0.0)
    kl = float(0.0)
    for j in range(acts):
        s = std[j]
        diff = actions[i, j] - mean[i, j]
        log_prob += -(diff * diff) / (2.0 * (s * s)) - wp.log(s) - HALF_LOG_2PI
        var_ratio = (old_std[i, j] / s) * (old_std[i, j] / s)
        t1 = ((old_mean[i, j] - mean[i, j]) / s) * ((old_mean[i, j] - mean[i, j]) / s)
        kl += 0.5 * (var_ratio + t1 - 1.0 - wp.log(var_ratio))
    ratio = wp.exp(log_prob - old_log_prob[i, 0])
    adv = advantages[i, 0]
    surrogate = -adv * ratio
    surrogate_clipped = -adv * wp.clamp(ratio, 1.0 - clip, 1.0 + clip)
    g_plain, g_clipped = max_grads(surrogate, surrogate_clipped)
    d_ratio = inv_n * (-adv) * (g_plain + g_clipped * clamp_passes(ratio, 1.0 - clip, 1.0 + clip))
    d_log_prob = d_ratio * ratio
    for j in range(acts):
        s = std[j]
        diff = actions[i, j] - mean[i, j]
        d_mean[i, j] = d_log_prob * diff / (s * s)
        terms[i, TERM_COLUMNS + j] = d_log_prob * ((diff * diff) / (s * s * s) - 1.0 / s)

    v = values[i, 0]
    ret = returns[i, 0]
    value_term = float(0.0)
    d_v = float(0.0)
    if clipped_value_loss != 0:
        vo = values_old[i, 0]
        v_clipped = vo + wp.clamp(v - vo, -clip, clip)
        plain = (v - ret) * (v - ret)
        clipped = (v_clipped - ret) * (v_clipped - ret)
        value_term = wp.max(plain, clipped)
        g_plain_v, g_clipped_v = max_grads(plain, clipped)
        d_v = g_plain_v * 2.0 * (v - ret) + g_clipped_v * 2.0 * (v_clipped - ret) * clamp_passes(v - vo, -clip, clip)
    else:
        value_term = (ret - v) * (ret - v)
        d_v = 2.0 * (v - ret)
    d_values[i, 0] = value_loss_coef * inv_n * d_v
    terms[i, 0] = value_term
    terms[i, 1] = wp.max(surrogate, surrogate_clipped)
    terms[i, 2] = kl


@wp.kernel
def finish_ppo_losses(
    term_sums: wp.array[wp.float32],
    std: wp.array[wp.float32],
    entropy_coef: wp.array[wp.float32],
    value_loss_coef: float,
    num_samples: int,
    desired_kl: float,
    adaptive: int,
    # in/out
    lr: wp.array[wp.float32],
    loss_sums: wp.array[wp.float32],
    # outputs
    d_std: wp.array[wp.float32],
    losses: wp.array[wp.float32],
):
    """One thread: the mini-batch's [loss, value loss, surrogate, entropy, KL] (`losses`) from the terms' sums, the
    entropy's gradient added to the standard deviation's, rsl-rl's adaptive step of the learning rate (divided by 1.5
    above 2 x desired KL, multiplied by 1.5 below half of it and above 0, within [1e-5, 1e-2]) and (value, surrogate,
    entropy) added to `loss_sums`."""
    inv_n = 1.0 / float(num_samples)
    value_loss = term_sums[0] * inv_n
    surrogate = term_sums[1] * inv_n
    kl = term_sums[2] * inv_n
    ent = entropy_coef[0]
    entropy = float(0.0)
    for j in range(std.shape[0]):
        entropy += 0.5 + HALF_LOG_2PI + wp.log(std[j])
        d_std[j] = term_sums[TERM_COLUMNS + j] - ent / std[j]
    losses[0] = surrogate + value_loss_coef * value_loss - ent * entropy
    losses[1] = value_loss
    losses[2] = surrogate
    losses[3] = entropy
    losses[4] = kl
    if adaptive != 0:
        rate = lr[0]
        if kl > desired_kl * 2.0:
            lr[0] = wp.max(rate / 1.5, 1e-5)
        elif kl < desired_kl / 2.0 and kl > 0.0:
            lr[0] = wp.min(rate * 1.5, 1e-2)
    loss_sums[0] = loss_sums[0] + value_loss
    loss_sums[1] = loss_sums[1] + surrogate
    loss_sums[2] = loss_sums[2] + entropy


def launch_evaluate_ppo_terms(mean, std, values, actions, old_log_prob, advantages, values_old, returns, old_mean,
                              old_std, clip: float, clipped_value_loss: bool, value_loss_coef: float, terms, d_mean,
                              d_values) -> None:
    """Launcher of `evaluate_ppo_terms` (one thread a sample, on Warp's current stream)."""
    wp.launch(evaluate_ppo_terms, dim=mean.shape[0],
              inputs=[mean, std, values, actions, old_log_prob, advantages, values_old, returns, old_mean, old_std,
                      float(clip), int(bool(clipped_value_loss)), float(value_loss_coef)],
              outputs=[terms, d_mean, d_values], device=mean.device)


def launch_finish_ppo_losses(term_sums, std, entropy_coef, value_loss_coef: float, num_samples: int, desired_kl: float,
                             adaptive: bool, lr, loss_sums, d_std, losses) -> None:
    """Launcher of `finish_ppo_losses` (one thread, on Warp's current stream)."""
    wp.launch(finish_ppo_losses, dim=1,
              inputs=[term_sums, std, entropy_coef, float(value_loss_coef), int(num_samples), float(desired_kl),
                      int(bool(adaptive)), lr, loss_sums],
              outputs=[d_std, losses], device=term_sums.device)
