"""`newton_servo.kernels.ppo_loss` against rsl-rl's PPO losses through torch's autograd, on a mini-batch where ratios
and values are clipped on both sides and others sit inside the clip range (the ties of `torch.max`)."""

from __future__ import annotations

import pytest
import torch
import warp as wp

from newton_servo.kernels.ppo_loss import TERM_COLUMNS, launch_evaluate_ppo_terms, launch_finish_ppo_losses

CLIP, VCOEF, ENT, DESIRED_KL = 0.2, 1.0, 0.01, 0.01


def _reference(mean, std, values, actions, old_log_prob, adv, values_old, returns, old_mean, old_std, clipped):
    """rsl-rl's `PPO.update` losses of one mini-batch (its formulas, verbatim in torch)."""
    dist = torch.distributions.Normal(mean, std)
    log_prob = dist.log_prob(actions).sum(-1)
    ratio = torch.exp(log_prob - old_log_prob.squeeze())
    a = adv.squeeze()
    surrogate = torch.max(-a * ratio, -a * torch.clamp(ratio, 1 - CLIP, 1 + CLIP)).mean()
    if clipped:
        v_clipped = values_old + (values - values_old).clamp(-CLIP, CLIP)
        value = torch.max((values - returns).pow(2), (v_clipped - returns).pow(2)).mean()
    else:
        value = (returns - values).pow(2).mean()
    entropy = dist.entropy().sum(-1).mean()
    kl = torch.distributions.kl_divergence(torch.distributions.Normal(old_mean, old_std), dist).sum(-1).mean()
    return surrogate + VCOEF * value - ENT * entropy, value, surrogate, entropy, kl, ratio


@pytest.mark.parametrize("clipped", [True, False])
def test_the_fused_losses_and_gradients_are_rsl_rls_through_autograd(clipped):
    g = torch.Generator().manual_seed(3)
    n, acts = 512, 4
    mean = torch.randn(n, acts, generator=g).requires_grad_()
    std = (0.5 + torch.rand(acts, generator=g)).requires_grad_()
    values = torch.randn(n, 1, generator=g).requires_grad_()
    actions = mean.detach() + std.detach() * torch.randn(n, acts, generator=g)
    old_mean = mean.detach() + 0.1 * torch.randn(n, acts, generator=g)
    old_std = (std.detach() * (1 + 0.1 * torch.randn(acts, generator=g))).expand(n, acts).contiguous()
    lp = torch.distributions.Normal(old_mean, old_std).log_prob(actions).sum(-1, keepdim=True)
    old_log_prob = lp + 0.3 * torch.randn(n, 1, generator=g)  # ratios from ~0.5 to ~2: clipped both ways, and not
    adv = torch.randn(n, 1, generator=g)
    values_old = values.detach() + 0.3 * torch.randn(n, 1, generator=g)
    returns = values.detach() + torch.randn(n, 1, generator=g)

    loss, value, surrogate, entropy, kl, ratio = _reference(mean, std, values, actions, old_log_prob, adv, values_old,
                                                            returns, old_mean, old_std, clipped)
    inside = ((ratio > 1 - CLIP) & (ratio < 1 + CLIP)).float().mean()
    assert 0.2 < inside < 0.8 and (ratio < 1 - CLIP).any() and (ratio > 1 + CLIP).any()
    loss.backward()

    wp.init()
    f = lambda t: wp.from_torch(t.detach().contiguous())  # noqa: E731
    terms = torch.zeros(n, TERM_COLUMNS + acts)
    d_mean, d_values = torch.zeros(n, acts), torch.zeros(n, 1)
    launch_evaluate_ppo_terms(f(mean), f(std), f(values), f(actions), f(old_log_prob), f(adv), f(values_old),
                              f(returns), f(old_mean), f(old_std), CLIP, clipped, VCOEF, f(terms), f(d_mean),
                              f(d_values))
    sums = terms.sum(0)
    lr, loss_sums = torch.tensor([1e-3]), torch.tensor([1.0, 2.0, 3.0])
    d_std, losses = torch.zeros(acts), torch.zeros(5)
    launch_finish_ppo_losses(f(sums), f(std), f(torch.tensor([ENT])), VCOEF, n, DESIRED_KL, True, f(lr),
                             f(loss_sums), f(d_std), f(losses))

    torch.testing.assert_close(losses, torch.stack([loss, value, surrogate, entropy, kl]).detach(), rtol=1e-5,
                               atol=1e-6)
    torch.testing.assert_close(d_mean, mean.grad, rtol=1e-4, atol=1e-7)
    torch.testing.assert_close(d_values, values.grad, rtol=1e-4, atol=1e-7)
    torch.testing.assert_close(d_std, std.grad, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(loss_sums, torch.tensor([1.0, 2.0, 3.0]) + torch.stack([value, surrogate, entropy])
                               .detach(), rtol=1e-5, atol=1e-6)
    expected_lr = 1e-3 / 1.5 if kl > 2 * DESIRED_KL else (1e-3 * 1.5 if kl < DESIRED_KL / 2 else 1e-3)
    assert float(lr) == pytest.approx(expected_lr, rel=1e-6)


@pytest.mark.parametrize("kl_scale, factor", [(100.0, 1 / 1.5), (1e-6, 1.5), (1.0, 1.0)])
def test_the_learning_rate_steps_as_rsl_rls_adaptive_rule(kl_scale, factor):
    wp.init()
    f = lambda t: wp.from_torch(t)  # noqa: E731
    sums = torch.tensor([0.0, 0.0, DESIRED_KL * kl_scale * 10, 0.0])  # the KL term's sum over 10 samples
    lr = torch.tensor([1e-3])
    launch_finish_ppo_losses(f(sums), f(torch.ones(1)), f(torch.zeros(1)), VCOEF, 10, DESIRED_KL, True, f(lr),
                             f(torch.zeros(3)), f(torch.zeros(1)), f(torch.zeros(5)))
    assert float(lr) == pytest.approx(1e-3 * factor, rel=1e-6)
    for start, kl, bound in ((1e-5, 1.0, 1e-5), (1e-2, 1e-9, 1e-2)):  # held within [1e-5, 1e-2]
        lr = torch.tensor([start])
        launch_finish_ppo_losses(f(torch.tensor([0.0, 0.0, kl * 10, 0.0])), f(torch.ones(1)), f(torch.zeros(1)),
                                 VCOEF, 10, DESIRED_KL, True, f(lr), f(torch.zeros(3)), f(torch.zeros(1)),
                                 f(torch.zeros(5)))
        assert float(lr) == pytest.approx(bound, rel=1e-6)
