"""Train skrl's PPO on the vectorised Gymnasium environment `NewtonServo-v0`, then evaluate it with our protocol.

The environment is `gymnasium.make_vec("NewtonServo-v0", vectorization_mode="vector_entry_point")` (a
`ServoVectorEnv`, every environment in one batch) behind skrl's Gymnasium wrapper; the policy and value networks and
the PPO settings are those of our own PPO (rsl-rl) where skrl has the field. The trained policy's mean action is then
flown through `newton_servo.evaluation.protocol.evaluate_agent` (SPEC 4's hard static setting), as any of ours is.

    pip install -e ".[skrl]"
    python examples/skrl_ppo.py --steps 4000000 [--num-envs 1024 --episodes 200 --runs 1 --json out.json]

Nothing is written but `--json`: skrl's TensorBoard and checkpoints are off (its experiment folder a temporary one).
"""

import tempfile
import time

import gymnasium
import skrl
import torch
from skrl.agents.torch import ExperimentCfg
from skrl.agents.torch.ppo import PPO, PPO_CFG
from skrl.envs.wrappers.torch import wrap_env
from skrl.memories.torch import RandomMemory
from skrl.models.torch import DeterministicMixin, GaussianMixin, Model
from skrl.resources.schedulers.torch import KLAdaptiveLR
from skrl.trainers.torch import SequentialTrainer, SequentialTrainerCfg
from skrl.utils import set_seed
from torch import nn

import newton_servo  # noqa: F401  (registers NewtonServo-v0)
from newton_servo.evaluation.external import evaluate_and_report, example_arguments

ROLLOUTS = 24
"""Steps per environment per update (newton-servo's PPO)."""


def mlp(n_in: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, 64), nn.ELU(), nn.Linear(64, 64), nn.ELU(), nn.Linear(64, n_out))


class Policy(GaussianMixin, Model):
    """Gaussian policy: an MLP's mean and a state-independent log standard deviation (initial std 1.0)."""

    def __init__(self, observation_space, action_space, device):
        Model.__init__(self, observation_space=observation_space, action_space=action_space, device=device)
        GaussianMixin.__init__(self, clip_actions=False)  # the environment clips the command to [-1, 1] itself
        self.net = mlp(self.num_observations, self.num_actions)
        self.log_std_parameter = nn.Parameter(torch.zeros(self.num_actions))

    def compute(self, inputs, role=""):
        return self.net(inputs["observations"]), {"log_std": self.log_std_parameter}


class Value(DeterministicMixin, Model):
    def __init__(self, observation_space, action_space, device):
        Model.__init__(self, observation_space=observation_space, action_space=action_space, device=device)
        DeterministicMixin.__init__(self)
        self.net = mlp(self.num_observations, 1)

    def compute(self, inputs, role=""):
        return self.net(inputs["observations"]), {}


class SameStepPPO(PPO):
    """skrl's PPO bootstraps a truncated episode from `next_observations`, which after a same-step auto-reset is the
    next episode's first observation: take the finished episodes' last one from `infos["final_obs"]` instead."""

    def record_transition(self, *, next_observations, infos, **kwargs):
        if "final_obs" in infos:
            done = torch.as_tensor(infos["_final_obs"], device=self.device).view(-1, 1)
            final = torch.as_tensor(infos["final_obs"], dtype=torch.float32, device=self.device)
            next_observations = torch.where(done, final, next_observations)
        super().record_transition(next_observations=next_observations, infos=infos, **kwargs)


def main() -> None:
    args = example_arguments(__doc__.splitlines()[0])

    set_seed(args.seed)  # random, numpy, torch.manual_seed and skrl's key (the wrapper's first reset(seed=...))
    env = wrap_env(gymnasium.make_vec("NewtonServo-v0", num_envs=args.num_envs, vectorization_mode="vector_entry_point",
                                      obs=args.obs, realism=args.realism, device="cpu"), wrapper="gymnasium")
    device = env.device
    models = {"policy": Policy(env.observation_space, env.action_space, device),
              "value": Value(env.observation_space, env.action_space, device)}
    cfg = PPO_CFG(rollouts=ROLLOUTS, learning_epochs=5, mini_batches=4, discount_factor=0.99, gae_lambda=0.95,
                  learning_rate=5e-4, learning_rate_scheduler=KLAdaptiveLR,
                  learning_rate_scheduler_kwargs={"kl_threshold": 0.01}, ratio_clip=0.2, value_clip=0.2,
                  entropy_loss_scale=0.005, value_loss_scale=1.0, grad_norm_clip=1.0, time_limit_bootstrap=True,
                  experiment=ExperimentCfg(directory=tempfile.gettempdir(), write_interval=0,
                                           checkpoint_interval=0))
    agent = SameStepPPO(models=models, memory=RandomMemory(memory_size=ROLLOUTS, num_envs=env.num_envs, device=device),
                observation_space=env.observation_space, action_space=env.action_space, device=device, cfg=cfg)
    timesteps = -(-args.steps // (env.num_envs * ROLLOUTS)) * ROLLOUTS  # whole updates, as train.py rounds up
    trainer = SequentialTrainer(env=env, agents=agent, cfg=SequentialTrainerCfg(
        timesteps=timesteps, headless=True, disable_progressbar=None, close_environment_at_exit=False))

    t0 = time.perf_counter()
    trainer.train()
    train_wall_s = time.perf_counter() - t0
    env.close()
    steps = timesteps * env.num_envs

    policy = agent.policy

    def act(obs):
        with torch.inference_mode():
            _, out = policy.act({"observations": torch.as_tensor(obs, dtype=torch.float32, device=device)},
                                role="policy")
            return out["mean_actions"].clamp(-1.0, 1.0).cpu().numpy()

    evaluate_and_report(act, args, "skrl", skrl.__version__, steps, train_wall_s)


if __name__ == "__main__":
    main()
