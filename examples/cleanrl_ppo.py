"""A cleanrl-style single-file PPO on the vectorised servo environment, then newton-servo's evaluation protocol.

    python examples/cleanrl_ppo.py --num-envs 1024 --steps 4000000

The environment is `gymnasium.make_vec("NewtonServo-v0", vectorization_mode="vector_entry_point")`: numpy in and
out, same-step auto-reset, the last observation of an episode that ended in `infos["final_obs"]`. PPO as cleanrl's
`ppo_continuous_action.py` (GAE, clipped surrogate, a state-independent log std), with two things it leaves out:
an episode cut by the time limit is bootstrapped from its final observation (not treated as a crash), and the
learning rate adapts to the KL divergence as rsl-rl's does. Settings as newton-servo's PPO (SPEC 5): 24 steps per
environment per update, 5 epochs of 4 minibatches, (64, 64) ELU networks, learning rate 5e-4, clip 0.2, entropy
0.005, gradient norm 1.0.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import torch
from torch import nn

import newton_servo  # noqa: F401 (registers NewtonServo-v0)
from newton_servo.evaluation.external import evaluate_and_report, example_arguments


def mlp(n_in: int, n_out: int, std: float = 1.0) -> nn.Sequential:
    layers = [nn.Linear(n_in, 64), nn.ELU(), nn.Linear(64, 64), nn.ELU(), nn.Linear(64, n_out)]
    nn.init.orthogonal_(layers[-1].weight, std)
    nn.init.zeros_(layers[-1].bias)
    return nn.Sequential(*layers)


class Agent(nn.Module):
    def __init__(self, n_obs: int, n_act: int):
        super().__init__()
        self.critic, self.actor = mlp(n_obs, 1), mlp(n_obs, n_act, 0.01)
        self.log_std = nn.Parameter(torch.zeros(n_act))

    def dist(self, obs: torch.Tensor) -> torch.distributions.Normal:
        return torch.distributions.Normal(self.actor(obs), self.log_std.exp())


def train(args) -> tuple[Agent, int, float]:
    env = gym.make_vec("NewtonServo-v0", num_envs=args.num_envs, vectorization_mode="vector_entry_point",
                       obs=args.obs, realism=args.realism, device="cpu")
    n, t = args.num_envs, 24
    torch.manual_seed(args.seed)
    agent = Agent(env.single_observation_space.shape[0], env.single_action_space.shape[0])
    opt = torch.optim.Adam(agent.parameters(), lr=5e-4)
    obs_buf = torch.zeros(t, n, env.single_observation_space.shape[0])
    act_buf = torch.zeros(t, n, env.single_action_space.shape[0])
    mu_buf = torch.zeros_like(act_buf)
    logp_buf, rew_buf, done_buf, val_buf = (torch.zeros(t, n) for _ in range(4))
    obs = torch.as_tensor(env.reset(seed=args.seed)[0])
    steps, t0 = 0, time.time()
    while steps < args.steps:
        for k in range(t):  # collect
            with torch.no_grad():
                d = agent.dist(obs)
                a = d.sample()
                val_buf[k], logp_buf[k] = agent.critic(obs).squeeze(-1), d.log_prob(a).sum(-1)
            obs_buf[k], act_buf[k], mu_buf[k] = obs, a, d.loc
            nxt, rew, term, trunc, info = env.step(a.clamp(-1.0, 1.0).numpy())
            rew = torch.as_tensor(rew)
            if trunc.any():  # the time limit is not a crash: bootstrap from the episode's last observation
                with torch.no_grad():
                    last = agent.critic(torch.as_tensor(info["final_obs"][trunc])).squeeze(-1)
                rew[torch.as_tensor(trunc)] += 0.99 * last
            rew_buf[k], done_buf[k] = rew, torch.as_tensor(term | trunc, dtype=torch.float32)
            obs = torch.as_tensor(nxt)
            steps += n
        with torch.no_grad():  # GAE(0.99, 0.95)
            adv, gae, nxt_val = torch.zeros(t, n), torch.zeros(n), agent.critic(obs).squeeze(-1)
            for k in reversed(range(t)):
                live = 1.0 - done_buf[k]
                delta = rew_buf[k] + 0.99 * nxt_val * live - val_buf[k]
                gae = delta + 0.99 * 0.95 * live * gae
                adv[k], nxt_val = gae, val_buf[k]
            ret = adv + val_buf
        b_obs, b_act, b_logp = obs_buf.flatten(0, 1), act_buf.flatten(0, 1), logp_buf.flatten()
        b_adv, b_ret, b_mu, std = adv.flatten(), ret.flatten(), mu_buf.flatten(0, 1), agent.log_std.exp().detach()
        for _ in range(5):  # update: 5 epochs of 4 minibatches
            for idx in torch.randperm(n * t).chunk(4):
                d = agent.dist(b_obs[idx])
                with torch.no_grad():  # rsl-rl's adaptive learning rate: the KL to the collecting policy (0.01)
                    kl = torch.distributions.kl_divergence(torch.distributions.Normal(b_mu[idx], std), d).sum(-1)
                    for g in opt.param_groups:
                        g["lr"] = (max(1e-5, g["lr"] / 1.5) if kl.mean() > 0.02 else
                                   min(1e-2, g["lr"] * 1.5) if kl.mean() < 0.005 else g["lr"])
                logp = d.log_prob(b_act[idx]).sum(-1)
                ratio = (logp - b_logp[idx]).exp()
                a_n = (b_adv[idx] - b_adv[idx].mean()) / (b_adv[idx].std() + 1e-8)
                pg = torch.max(-a_n * ratio, -a_n * ratio.clamp(0.8, 1.2)).mean()
                v = ((agent.critic(b_obs[idx]).squeeze(-1) - b_ret[idx]) ** 2).mean()
                loss = pg + 1.0 * v - 0.005 * d.entropy().sum(-1).mean()
                opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), 1.0)
                opt.step()
    return agent, steps, time.time() - t0


def main() -> None:
    args = example_arguments(__doc__.splitlines()[0])
    agent, steps, wall = train(args)

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return agent.actor(torch.as_tensor(obs)).clamp(-1.0, 1.0).numpy()

    evaluate_and_report(act, args, "cleanrl-style", "examples/cleanrl_ppo.py", steps, wall)


if __name__ == "__main__":
    main()
