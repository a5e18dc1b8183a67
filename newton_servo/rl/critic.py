"""SHAC's critic (Xu et al., ICLR 2022) for the APG trainer: V(o, h), the value of a window's end state from the
policy's observation and the drone's height (which the 12D observation lacks, and on which the episode's end turns).

It is fitted to the windows' bootstrapped returns, R = sum of the window's rewards + gamma^T alive V(o_T, h_T), from
each window's start, or (`apg.critic_lambda` >= 0) to the TD(lambda) returns of every step (`lambda_returns`), as
SHAC's paper does; the actor's loss takes -gamma^T alive V(o_T, h_T), whose gradient (`value_and_grad`) enters
the tape at the window's end. A crashed environment (`alive` 0) has no value beyond its crash, as in the environment,
where its episode ends there.
"""

from __future__ import annotations

import numpy as np
import torch


class Critic:
    """An ELU MLP on [observation, height], trained by Adam on squared error, on `device` (its inputs are torch tensors
    or NumPy arrays; what it returns is torch, on `device`). Its initial weights are drawn on the CPU from `seed`, the
    same on every device."""

    def __init__(self, num_obs: int, hidden_dims: tuple[int, ...], learning_rate: float, seed: int,
                 device: str | torch.device = "cpu"):
        torch.manual_seed(seed + 7919)
        layers, width = [], num_obs + 1
        for h in hidden_dims:
            layers += [torch.nn.Linear(width, h), torch.nn.ELU()]
            width = h
        layers.append(torch.nn.Linear(width, 1))
        self.device = torch.device(device)
        self.net = torch.nn.Sequential(*layers).to(self.device)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=learning_rate)

    def _tensor(self, a) -> torch.Tensor:
        return torch.as_tensor(a, device=self.device)

    def _inputs(self, obs, height) -> torch.Tensor:
        x = torch.cat([self._tensor(obs), self._tensor(height)[:, None]], dim=1).float()
        return torch.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)

    def value(self, obs, height) -> torch.Tensor:
        """V (N,), off the autograd graph."""
        with torch.no_grad():
            return self.net(self._inputs(obs, height))[:, 0]

    def value_and_grad(self, obs, height) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(V (N,), dV/d obs (N, num_obs), dV/d height (N,))."""
        x = self._inputs(obs, height).requires_grad_(True)
        v = self.net(x)[:, 0]
        (g,) = torch.autograd.grad(v.sum(), x)
        return v.detach(), g[:, :-1], g[:, -1]

    def fit(self, obs, height, targets, epochs: int) -> float:
        """`epochs` Adam steps on the batch's finite targets (a diverged drone's return is not one); the last step's
        mean squared error."""
        targets = self._tensor(targets)
        keep = torch.isfinite(targets)
        if not bool(keep.any()):
            return float("nan")
        x, y = self._inputs(obs, height)[keep], targets[keep].float()
        loss = torch.zeros(())
        for _ in range(epochs):
            loss = torch.mean((self.net(x)[:, 0] - y) ** 2)
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
        return float(loss.detach())


def lambda_returns(rewards, alive, values, gamma: float, lam: float):
    """(T, N) TD(lambda) returns of a window, in float64, NumPy arrays or torch tensors alike: rewards[t] is r_t into
    state t + 1, alive[t] 1 where the drone still flies in state t + 1, values[t] = V(s_{t+1}) (T rows).
    G_{T-1} = r + gamma a V_T; G_t = r_t + gamma a_{t+1} ((1 - lambda) V_{t+1} + lambda G_{t+1}): a crash ends the
    return (no value beyond it)."""
    T = rewards.shape[0]
    stack = torch.stack if torch.is_tensor(rewards) else np.stack
    out = [None] * T
    nxt = values[T - 1].double() if torch.is_tensor(values) else values[T - 1].astype(np.float64)
    for t in range(T - 1, -1, -1):
        out[t] = rewards[t] + gamma * alive[t] * nxt
        if t > 0:
            nxt = (1.0 - lam) * values[t - 1] + lam * out[t]
    return stack(out)
