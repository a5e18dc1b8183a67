"""`window_graph`: a differentiable window replayed as Warp CPU graphs, the actor's torch layers between them, gives
the eager window's terms, loss and gradients bit for bit, over windows and resets, ideal and under the crazyflie
preset (latency rings, camera rate, noise, randomised vehicles); and a whole APG run is the eager run's. As CUDA
graphs (on a machine with CUDA), the eager window's to float rounding."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import warp as wp

from newton_servo.config import EnvConfig, replace
from newton_servo.config.presets import with_realism
from newton_servo.control.diff_rollout import RolloutConfig
from newton_servo.rl.apg import actor_parameters, initial_actor, train_apg
from newton_servo.rl.diff_policy import PolicyRollout
from newton_servo.rl.train_config import TrainConfig, make_train_config
from newton_servo.rl.window_graph import WindowGraphs


def _windows(graph: bool, realism: str, count: int = 5, exploration: float = 0.0, device: str = "cpu") -> list:
    params = actor_parameters(initial_actor(TrainConfig()))
    cfg = with_realism(EnvConfig(num_envs=6, device=device), realism)
    cfg = replace(cfg, **{"sim.episode_length_s": 12 * cfg.sim.policy_dt_s})  # a reset every second window
    rollout = PolicyRollout(cfg, RolloutConfig(num_envs=6, horizon=6), (64, 64), "elu", window_graph=graph,
                            exploration_std=exploration)
    rollout.set_parameters(params)
    rollout.start(5)
    out = []
    for k in range(count):
        tape = rollout.record()
        assert isinstance(tape, WindowGraphs) == (graph and k > 0)  # recorded at the second, replayed after
        tape.backward(loss=rollout.loss)
        out.append((rollout.terms.numpy().copy(), float(rollout.loss.numpy()[0]), rollout.parameter_grads()))
        tape.zero()
        assert all(not np.any(g) for g in rollout.parameter_grads())  # the gradients were cleared
        rollout.set_parameters([p * (1.0 + 0.01 * (k + 1)) for p in params])  # the weights change between windows
        rollout.advance()
    return out


@pytest.mark.parametrize("realism,exploration", [("ideal", 0.0), ("crazyflie", 0.0), ("ideal", 0.3)])
def test_the_replayed_window_is_the_eager_one_bit_for_bit(realism, exploration):
    eager, graphed = _windows(False, realism, exploration=exploration), _windows(True, realism, exploration=exploration)
    for (terms_a, loss_a, grads_a), (terms_b, loss_b, grads_b) in zip(eager, graphed, strict=True):
        np.testing.assert_array_equal(terms_a, terms_b)
        assert loss_a == loss_b
        for a, b in zip(grads_a, grads_b, strict=True):
            np.testing.assert_array_equal(a, b)
    losses = [w[1] for w in eager]
    assert len(set(losses)) == len(losses)  # every window is its own (the replays are not the recording again)


@pytest.mark.skipif(not wp.is_cuda_available(), reason="CUDA only")
@pytest.mark.parametrize("realism,exploration", [("ideal", 0.0), ("crazyflie", 0.3)])
def test_the_replayed_cuda_window_is_the_eager_one(realism, exploration):
    """As CUDA graphs: the eager window's terms, loss and gradients (to float rounding: the loss's atomic sums on a GPU
    add in no fixed order)."""
    eager = _windows(False, realism, exploration=exploration, device="cuda:0")
    graphed = _windows(True, realism, exploration=exploration, device="cuda:0")
    for (terms_a, loss_a, grads_a), (terms_b, loss_b, grads_b) in zip(eager, graphed, strict=True):
        np.testing.assert_allclose(terms_b, terms_a, rtol=1e-4, atol=1e-6)
        assert loss_b == pytest.approx(loss_a, rel=1e-4)
        for a, b in zip(grads_a, grads_b, strict=True):
            np.testing.assert_allclose(b, a, rtol=1e-3, atol=1e-4 * max(1e-6, float(np.abs(a).max())))
    losses = [w[1] for w in graphed]
    assert len(set(losses)) == len(losses)


def test_an_apg_run_with_the_window_graphs_is_the_eager_run(tmp_path):
    def run(graph: bool, name: str):
        cfg = make_train_config("cpu", 8, 3, iterations=4, save_interval=10**6)
        cfg = dataclasses.replace(cfg, algorithm="shac",
                                  apg=dataclasses.replace(cfg.apg, horizon=8, window_graph=graph, critic_warmup=1))
        return [(h["window_return"], h["grad_norm"]) for h in train_apg(cfg, tmp_path / name, quiet=True).history]

    eager, graphed = run(False, "eager"), run(True, "graph")
    assert eager == graphed
    assert len({g for _, g in eager}) == len(eager)
