"""Reference fixtures that pin behaviour: a tiny run folder with its evaluation numbers, traces of the environment,
and the tuners' numbers (tests/fixtures/). They were made with the code of commit 288d4aa, before the package was
split into layers, by `python tests/reference.py` (then with that code's module paths; `cem_score_fresh` was added
from the same code); tests/test_reference.py re-evaluates and replays them. Remake them
only for a change of behaviour that is meant, and say so in the commit.
"""

from __future__ import annotations

import json
import pathlib
import shutil
import sys

import numpy as np

FIXTURES = pathlib.Path(__file__).resolve().parent / "fixtures"
RUN = FIXTURES / "run_direct_64"
"""Direct PPO, 64 environments, 2 iterations of 24 steps, CPU, seed 0: its config, curves, checkpoints and exports."""
RUN_EVAL = dict(episodes=16, runs=2, seed=1000)
"""The evaluation of the fixture run: hard static, from the study's policy evaluation seed."""
STEPS = 200
TRACES = {
    # the default environment: the paper's ideal vehicle, nominal conditions (no time-out within 200 steps)
    "default": {"num_envs": 16, "seed": 7, "changes": {}},
    # 1 s episodes (time-outs), helix motion and every evaluation-time perturbation (their RNG draws)
    "short_perturbed": {"num_envs": 16, "seed": 11, "changes": {
        "sim.episode_length_s": 1.0, "conditions.motion": "helix", "conditions.cue_noise_std": 0.1,
        "conditions.action_noise_std": 0.1, "conditions.cue_dropout_prob": 0.1}},
}
CEM_SCORE = dict(kind="classical3d", episodes=6, seed=3)
"""`score_population` of the hand-set and the naive gains (2 candidates x 6 episodes, common random numbers)."""
GRADIENT = dict(num_envs=4, horizon=10, seed=5)
"""A differentiable rollout of Classical 3D: its loss and gradient with respect to `GRADIENT_GAINS`."""
GRADIENT_GAINS = {"kp_u": 0.22342878008244021, "kd_u": 0.009371301038410034, "kd_wz": 0.022809354388273324,
                  "kp_v": 1.5189208834296153, "kd_v": 0.038245879190426754, "kd_vz": 0.2729945441245459,
                  "kp_r": 0.4633276018540235, "kd_r": 0.04628119818186961, "kp_p": 0.5072837888254759,
                  "kd_p": 0.04226741234979225, "kp_d": 0.22472984976371096, "kd_d": 0.3312338864555293}
"""Classical 3D's tuned gains at 288d4aa (configs/classical_gains.json then; the file has been retuned since)."""


def trace_actions(name: str, hover: float) -> np.ndarray:
    """(STEPS, N, 4) actions from a fixed stream: the first half of the environments act at random in [-1, 1] (they
    crash and reset), the second half hover with a little noise (they fly on)."""
    n = TRACES[name]["num_envs"]
    a = np.random.default_rng(1234).uniform(-1.0, 1.0, (STEPS, n, 4)).astype(np.float32)
    calm = a[:, n // 2:] * np.float32(0.2)
    calm[..., 0] += np.float32(hover)
    a[:, n // 2:] = calm
    return a


def record_trace(env, actions: np.ndarray) -> dict[str, np.ndarray]:
    """Observations, rewards, dones, time-outs and the episode log of `env` stepped with `actions` from its
    construction (which resets it with its config's seed)."""
    import torch  # noqa: PLC0415

    obs = env.get_observations()
    out = {"policy": [obs["policy"].clone()], "critic": [obs["critic"].clone()], "reward": [], "done": [],
           "time_out": [], "log": []}
    for a in actions:
        obs, rew, done, extras = env.step(torch.from_numpy(a))
        out["policy"].append(obs["policy"].clone())
        out["critic"].append(obs["critic"].clone())
        out["reward"].append(rew.clone())
        out["done"].append(done.clone())
        out["time_out"].append(extras["time_outs"].clone())
        out["log"].append(env.log_tensor.clone())
    return {k: torch.stack(v).numpy() for k, v in out.items()}


def make_fixtures() -> None:
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
    from conftest import make_env  # noqa: PLC0415

    from newton_servo.config import apply_overrides  # noqa: PLC0415
    from newton_servo.rl.train import train  # noqa: PLC0415
    from newton_servo.rl.train_config import TrainConfig  # noqa: PLC0415

    FIXTURES.mkdir(exist_ok=True)
    for name, spec in TRACES.items():
        env = make_env(spec["num_envs"], "cpu", seed=spec["seed"], **spec["changes"])
        trace = record_trace(env, trace_actions(name, env.hover_action))
        np.savez_compressed(FIXTURES / f"trace_{name}.npz", actions=trace_actions(name, env.hover_action), **trace)
    if RUN.exists():
        shutil.rmtree(RUN)
    train(apply_overrides(TrainConfig(), {"env.num_envs": 64, "iterations": 2, "curriculum.kind": "direct"}),
          RUN, quiet=True)
    for p in RUN.glob("events.out.tfevents.*"):
        p.unlink()
    numbers = {"run_eval": run_eval(), "cem_score": cem_score(), "cem_score_fresh": cem_score(crn=False),
               "gradient": gradient()}
    (FIXTURES / "reference_numbers.json").write_text(json.dumps(numbers, indent=1, sort_keys=True) + "\n")


def run_eval() -> dict:
    """The metrics of the fixture run's checkpoint under `RUN_EVAL`, as the study evaluates a policy."""
    from newton_servo.config import EnvConfig  # noqa: PLC0415
    from newton_servo.control.agents import PolicyAgent  # noqa: PLC0415
    from newton_servo.evaluation.protocol import EvalConfig, evaluate_agent  # noqa: PLC0415

    agent = PolicyAgent(RUN / "model_2.pt", "cpu")
    res = evaluate_agent(lambda env: agent, EnvConfig(device="cpu", obs=agent.obs), EvalConfig(**RUN_EVAL),
                         progress=False)
    return json.loads(json.dumps(res["metrics"]))


def cem_score(crn: bool = True) -> list[float]:
    """With `crn`, every candidate meets the same episodes; without, the search's fresh re-scoring."""
    from newton_servo.config import EnvConfig  # noqa: PLC0415
    from newton_servo.control.controllers import ServoGains  # noqa: PLC0415
    from newton_servo.control.diff_tuning import naive_gains  # noqa: PLC0415
    from newton_servo.control.tuning import gains_to_vector, score_population  # noqa: PLC0415
    from newton_servo.sim.env import ServoEnv  # noqa: PLC0415

    env = ServoEnv(EnvConfig(num_envs=2 * CEM_SCORE["episodes"]))
    gains = np.stack([gains_to_vector(ServoGains()), gains_to_vector(naive_gains())])
    return [float(x) for x in score_population(env, CEM_SCORE["kind"], gains, CEM_SCORE["episodes"],
                                               CEM_SCORE["seed"], crn=crn)]


def gradient() -> dict:
    from newton_servo.config import EnvConfig  # noqa: PLC0415
    from newton_servo.control.diff_rollout import DiffRollout, RolloutConfig  # noqa: PLC0415

    r = DiffRollout(EnvConfig(), RolloutConfig(num_envs=GRADIENT["num_envs"], horizon=GRADIENT["horizon"]))
    r.reset(seed=GRADIENT["seed"])
    loss, grad, _ = r.gradient(np.array([GRADIENT_GAINS[k] for k in GRADIENT_GAINS]))
    return {"loss": loss, "grad": [float(x) for x in grad]}


if __name__ == "__main__":
    make_fixtures()
