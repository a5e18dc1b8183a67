"""`newton_servo.rl.rollout`: the rollout body is rsl-rl's collection loop (CPU: the same samples, returns and
losses on the same seed as a verbatim copy of `OnPolicyRunner.learn`'s loop), and the replayed CUDA graph gives the
eager body's storage (CUDA only), with the actor's own random draws too."""

from __future__ import annotations

import pytest
import torch

from newton_servo.config import apply_overrides
from newton_servo.rl.logger import IterationLog
from newton_servo.rl.rollout import Rollout, capture_safe_sampling
from newton_servo.rl.train import make_runner
from newton_servo.rl.train_config import TrainConfig

FIELDS = ("actions", "rewards", "dones", "values", "actions_log_prob")


def _runner(tmp_path, name: str, device: str = "cpu"):
    cfg = apply_overrides(TrainConfig(), {"env.num_envs": 32, "env.device": device, "iterations": 3,
                                          "ppo.num_steps_per_env": 12, "save_interval": 100})
    return make_runner(cfg, tmp_path / name, print_every=1, quiet=True)


def _log(runner) -> IterationLog:
    return IterationLog(runner.env, None, runner.cfg["num_steps_per_env"], 0, 1, False)


def _rsl_rl_loop(runner, obs, log):
    """rsl-rl 5.5's `OnPolicyRunner.learn` rollout, verbatim but for its NaN check and its logger (our log
    kernel instead)."""
    env, alg = runner.env, runner.alg
    for _ in range(runner.cfg["num_steps_per_env"]):
        actions = alg.act(obs)
        obs, rewards, dones, extras = env.step(actions.to(env.device))
        obs, rewards, dones = (obs.to(runner.device), rewards.to(runner.device), dones.to(runner.device))
        alg.process_env_step(obs, rewards, dones, extras)
        log.add_step()
    return obs


def _snapshot(runner, log) -> dict:
    st = runner.alg.storage
    out = {k: getattr(st, k).clone() for k in FIELDS}
    out["obs"] = st.observations["policy"].clone()
    out["log"] = log.acc.clone()
    return out


@pytest.mark.parametrize("returns", [False, True])
def test_the_rollout_body_gives_rsl_rls_samples_returns_and_losses(tmp_path, returns):
    """With `returns` the body ends with rsl-rl's `compute_returns` itself (as the runner's collection does); without,
    the test calls it after the body, as rsl-rl's runner does after its loop."""
    eager, body = _runner(tmp_path, "eager"), _runner(tmp_path, "body")
    logs = {"eager": _log(eager), "body": _log(body)}
    obs = {"eager": eager.env.get_observations(), "body": body.env.get_observations()}
    rollout = Rollout(body.env, body.alg, logs["body"], body.cfg["num_steps_per_env"], returns=returns)
    assert not rollout.graph  # on a CPU the body runs eagerly
    for it in range(2):  # two iterations: the second goes on from the first's environments
        seen = {}
        for name, runner in (("eager", eager), ("body", body)):
            torch.manual_seed(10 + it)
            with torch.inference_mode():
                logs[name].begin()
                obs[name] = (_rsl_rl_loop(runner, obs[name], logs[name]) if name == "eager"
                             else rollout.collect(obs[name]))
                seen[name] = _snapshot(runner, logs[name])
                if name == "eager" or not returns:
                    runner.alg.compute_returns(obs[name])
                seen[name]["returns"] = runner.alg.storage.returns.clone()
                seen[name]["advantages"] = runner.alg.storage.advantages.clone()
            seen[name]["loss"] = runner.alg.update()
        assert seen["eager"]["rewards"].abs().sum() > 0 and seen["eager"]["log"].abs().sum() > 0
        for key in (*FIELDS, "obs", "log", "returns", "advantages"):
            torch.testing.assert_close(seen["body"][key], seen["eager"][key], rtol=0, atol=0, msg=key)
        assert seen["body"]["loss"] == pytest.approx(seen["eager"]["loss"], rel=1e-6)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA only")
def test_the_replayed_rollout_graph_fills_the_storage_as_the_eager_body(tmp_path):
    """On CUDA, with each action its distribution's mean (the graph's and the eager random streams need not agree): the
    replayed graph's samples, returns and advantages (`compute_returns` captured with the steps) equal the eager
    body's from the same environments, iteration after iteration."""
    runs = {name: _runner(tmp_path, name, "cuda:0") for name in ("eager", "graph")}
    logs = {name: _log(r) for name, r in runs.items()}
    rollouts = {name: Rollout(r.env, r.alg, logs[name], r.cfg["num_steps_per_env"], graph=name == "graph",
                              returns=True) for name, r in runs.items()}
    assert rollouts["graph"].graph
    obs = {name: r.env.get_observations() for name, r in runs.items()}
    for r in runs.values():  # the distribution's mean as its sample: no random stream to agree on
        dist = r.alg.actor.distribution
        dist.sample = lambda d=dist: d._distribution.mean
    for it in range(4):  # warm-up, capture, two replays
        seen = {}
        for name, runner in runs.items():
            with torch.inference_mode():
                logs[name].begin()
                obs[name] = rollouts[name].collect(obs[name])
                torch.cuda.synchronize()
                seen[name] = _snapshot(runner, logs[name])
                seen[name]["returns"] = runner.alg.storage.returns.clone()
                seen[name]["advantages"] = runner.alg.storage.advantages.clone()
            runner.alg.storage.clear()
        for key in (*FIELDS, "obs", "log", "returns", "advantages"):
            torch.testing.assert_close(seen["graph"][key], seen["eager"][key], rtol=1e-5, atol=1e-5, msg=f"{key} {it}")


def test_capture_safe_sampling_draws_torch_normals_values(tmp_path):
    """The graph's sampler (mean + std * N(0, 1)) gives torch.normal's values from the same generator state."""
    dist = _runner(tmp_path, "r").alg.actor.distribution
    dist.update(torch.randn(64, 4))
    torch.manual_seed(3)
    expected = dist.sample()
    capture_safe_sampling(dist)
    torch.manual_seed(3)
    got = dist.sample()
    torch.testing.assert_close(got, expected, rtol=0, atol=0)
    assert not torch.equal(got, dist.sample())  # a fresh draw each call


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA only")
def test_the_rollout_graph_captures_the_actors_random_draws(tmp_path):
    """On CUDA with the actor's own sampling: the capture succeeds, and each replay stores fresh actions whose
    standardised residuals from the distribution's mean are N(0, 1)."""
    runner = _runner(tmp_path, "graph", "cuda:0")
    log = _log(runner)
    rollout = Rollout(runner.env, runner.alg, log, runner.cfg["num_steps_per_env"], graph=True)
    obs, actions = runner.env.get_observations(), []
    for _ in range(4):  # warm-up, capture, two replays
        with torch.inference_mode():
            log.begin()
            obs = rollout.collect(obs)
            torch.cuda.synchronize()
            st = runner.alg.storage
            actions.append(st.actions.clone())
            mu, sigma = st.distribution_params
            z = (st.actions - mu) / sigma
        assert torch.isfinite(z).all()
        assert abs(float(z.mean())) < 0.1 and abs(float(z.std()) - 1.0) < 0.1
        runner.alg.storage.clear()
    assert not torch.equal(actions[2], actions[3])
