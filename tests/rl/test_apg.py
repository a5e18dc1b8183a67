"""Analytic policy gradients (issue 29): the actor's kernels against NumPy, the policy gradient through the
differentiable rollout against finite differences along random directions, and an APG run as a run folder that the
evaluation and the exports take unchanged."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import warp as wp

from newton_servo.config import EnvConfig, apply_overrides
from newton_servo.control.agents import PolicyAgent
from newton_servo.control.diff_rollout import RolloutConfig
from newton_servo.evaluation.jobs import agent_setup
from newton_servo.rl.apg import actor_parameters, initial_actor, train_apg
from newton_servo.rl.critic import lambda_returns
from newton_servo.rl.diff_policy import PolicyRollout
from newton_servo.rl.tape_mlp import TapeMLP
from newton_servo.rl.train_config import TrainConfig
from newton_servo.runio import RunError, read_curves

ACTS = {"identity": (lambda z: z, lambda z: np.ones_like(z)),
        "elu": (lambda z: np.where(z < 0, np.expm1(np.minimum(z, 0)), z), lambda z: np.where(z < 0, np.exp(z), 1.0)),
        "tanh": (np.tanh, lambda z: 1.0 - np.tanh(z) ** 2)}


@pytest.mark.parametrize("act", list(ACTS))
def test_the_actor_layers_and_their_gradients_match_numpy(act):
    """Two steps of a 7-6-3 MLP on the tape: outputs and every gradient (weights and biases over both steps, each
    input's) equal NumPy's, with an input gradient already there accumulated, as Warp's adjoints are."""
    rng = np.random.default_rng(0)
    n, dims = 5, (7, 6, 3)
    xs = [wp.array(rng.normal(size=(n, dims[0])).astype(np.float32), requires_grad=True) for _ in range(2)]
    mlp = TapeMLP(dims, act, xs, "cpu")
    params = [rng.normal(size=a.shape).astype(np.float32) for a in mlp.parameter_arrays()]
    for a, p in zip(mlp.parameter_arrays(), params, strict=True):
        a.assign(p)
    prior = rng.normal(size=(n, dims[0])).astype(np.float32)
    xs[1].grad.assign(prior)
    tape = wp.Tape()
    with tape:
        outs = [mlp.forward(t, tape) for t in range(2)]
    seeds = [rng.normal(size=(n, dims[-1])).astype(np.float32) for _ in range(2)]
    tape.backward(grads={o: wp.array(s) for o, s in zip(outs, seeds, strict=True)})
    W0, b0, W1, b1 = (p.astype(np.float64) for p in params)
    f, df = ACTS[act]
    gW0, gb0, gW1, gb1 = (np.zeros_like(p) for p in (W0, b0, W1, b1))
    for t in range(2):
        X = xs[t].numpy().astype(np.float64)
        z0 = X @ W0.T + b0
        y0 = f(z0)
        np.testing.assert_allclose(outs[t].numpy(), y0 @ W1.T + b1, atol=1e-5)
        g1 = seeds[t].astype(np.float64)
        gW1 += g1.T @ y0
        gb1 += g1.sum(0)
        g0 = (g1 @ W1) * df(z0)
        gW0 += g0.T @ X
        gb0 += g0.sum(0)
        np.testing.assert_allclose(xs[t].grad.numpy(), g0 @ W0 + (prior if t == 1 else 0.0), atol=1e-4)
    for a, want in zip(mlp.parameter_arrays(), (gW0, gb0, gW1, gb1), strict=True):
        np.testing.assert_allclose(a.grad.numpy(), want, atol=1e-4)
    tape.zero()
    assert not mlp.weights[0].grad.numpy().any()


@pytest.mark.parametrize("exploration,pull", [(0.0, 0.0), (0.1, 0.5)])
def test_the_policy_gradient_matches_finite_differences(exploration, pull):
    """16 policy steps of 8 environments: the tape's directional derivative of the loss along 6 random unit
    directions of the actor's parameters equals the central difference (float32, step 1e-2); with exploration noise,
    the same draw on both sides (a window's noise is a fixed draw, the gradient the mean's), and a depth and a centre
    pull."""
    rollout = PolicyRollout(EnvConfig(num_envs=8), RolloutConfig(num_envs=8, horizon=16, depth_pull=pull,
                                                                 center_pull=pull), (64, 64),
                            "elu", exploration_std=exploration)
    rng = np.random.default_rng(0)
    start = actor_parameters(initial_actor(TrainConfig()))
    p0 = [p + 0.05 * rng.normal(size=p.shape).astype(np.float32) for p in start]

    def loss(params):
        rollout.start(3)
        rollout.set_parameters(params)
        rollout.forward()
        return float(rollout.loss.numpy()[0])

    rollout.start(3)
    rollout.set_parameters(p0)
    tape = rollout.record()
    tape.backward(loss=rollout.loss)
    grads = rollout.parameter_grads()
    tape.zero()
    compared = 0
    for _ in range(6):
        d = [rng.normal(size=p.shape).astype(np.float32) for p in p0]
        norm = np.sqrt(sum(float((x ** 2).sum()) for x in d))
        d = [x / norm for x in d]
        analytic = sum(float((g * x).sum()) for g, x in zip(grads, d, strict=True))
        eps = 1e-2
        fd = (loss([p + eps * x for p, x in zip(p0, d, strict=True)])
              - loss([p - eps * x for p, x in zip(p0, d, strict=True)])) / (2 * eps)
        assert abs(analytic - fd) <= 0.02 * abs(fd) + 1e-4, (analytic, fd)
        compared += abs(fd) > 1e-3
    assert compared >= 3  # most directions move the loss


@pytest.mark.parametrize("algorithm,lam", [("apg", -1.0), ("shac", -1.0), ("shac", 0.95)])
def test_an_apg_run_is_a_run_folder_the_evaluation_takes(algorithm, lam, tmp_path):
    cfg = apply_overrides(TrainConfig(), {"algorithm": algorithm, "env.num_envs": 8, "apg.horizon": 8,
                                          "iterations": 3, "save_interval": 2, "apg.critic_warmup": 1,
                                          "apg.critic_lambda": lam})
    result = train_apg(cfg, tmp_path / "run", quiet=True)
    run = tmp_path / "run"
    assert result.iterations == 3 and result.env_steps == 3 * 8 * 8
    assert {"config.json", "curves.csv", "model_2.pt", "model_3.pt", "policy.onnx", "policy.pt"} <= {
        p.name for p in run.iterdir()}
    agent = PolicyAgent(run / "model_3.pt", "cpu")
    assert agent.meta["algorithm"] == algorithm and agent.num_obs == 12
    params = actor_parameters(agent.actor)
    assert not all(np.allclose(a, b) for a, b in zip(params, actor_parameters(initial_actor(cfg)), strict=True))
    setup = agent_setup(str(run), "cpu")  # the evaluation reads it as any run
    assert setup.env_cfg.obs == "full"
    assert all(np.isfinite(h["grad_norm"]) for h in result.history)
    if algorithm == "shac":  # the critic was fitted
        assert all(np.isfinite(h["critic_loss"]) for h in result.history)
    curves = read_curves(run)  # the run's own columns: its window returns and gradient norms
    assert [r["iteration"] for r in curves] == [1, 2, 3]
    for key in ("window_return", "grad_norm", "collect_s", "learn_s"):
        np.testing.assert_allclose([r[key] for r in curves], [h[key] for h in result.history], rtol=1e-6)


@pytest.mark.parametrize("key", ["window_return", "alive_return"])
def test_best_selection_keeps_the_policy_of_the_best_windows(key, tmp_path):
    """`policy_selection = 'best'`: `model_best.pt` holds the averaged policy of the iteration whose mean window return
    (or return up to each crash, `apg.selection_key`) over the selection window was the run's highest; it is the run's
    policy, and policy.pt exports it."""
    from newton_servo.rl.selection import run_policy

    cfg = apply_overrides(TrainConfig(), {"algorithm": "shac", "env.num_envs": 8, "apg.horizon": 8, "iterations": 6,
                                          "save_interval": 1, "apg.critic_warmup": 1, "policy_selection": "best",
                                          "selection_window": 2, "apg.learning_rate": 0.05, "apg.selection_key": key})
    result = train_apg(cfg, tmp_path / "run", quiet=True)
    run = tmp_path / "run"
    assert run_policy(run) == run / "model_best.pt"
    chosen = PolicyAgent(run / "model_best.pt", "cpu").meta["selection"]
    assert chosen["key"] == key
    w = [h[key] for h in result.history]
    scores = {it: (w[it - 2] + w[it - 1]) / 2 for it in range(2, 7)}
    assert chosen["iteration"] == max(scores, key=scores.get)
    assert chosen["score"] == pytest.approx(max(scores.values()))
    best = actor_parameters(PolicyAgent(run / "model_best.pt", "cpu").actor)
    same = actor_parameters(PolicyAgent(run / f"model_{chosen['iteration']}.pt", "cpu").actor)
    assert all(np.array_equal(a, b) for a, b in zip(best, same, strict=True))  # the averaged policy of that iteration
    from tensordict import TensorDict

    exported = torch.jit.load(str(run / "policy.pt"))
    obs = torch.randn(5, 12)
    actor = PolicyAgent(run / "model_best.pt", "cpu").actor
    torch.testing.assert_close(exported(obs), actor(TensorDict({"policy": obs}, batch_size=[5])))


def test_apg_refuses_what_its_model_does_not_hold(tmp_path):
    cfg = apply_overrides(TrainConfig(), {"algorithm": "apg", "env.randomization.focal_scale": (0.9, 1.1)})
    with pytest.raises(RunError, match="focal_scale"):
        train_apg(cfg, tmp_path / "run")
    with pytest.raises(RunError, match="final_lr_fraction"):
        train_apg(apply_overrides(TrainConfig(), {"algorithm": "apg", "apg.final_lr_fraction": 2.0}), tmp_path / "run")
    with pytest.raises(RunError, match="--obs full"):
        train_apg(apply_overrides(TrainConfig(), {"algorithm": "apg", "env.obs": "memory"}), tmp_path / "run")


@pytest.mark.slow
def test_a_one_minute_apg_run_raises_the_rasterised_evaluation_reward(tmp_path):
    """Issue 29's check: APG for at most 60 s of the 2-core CPU (these 100 iterations of 64 environments x 64 steps,
    409,600 env-steps, take about 20 s there) raises the policy's hard-static reward in the rasterised environment by
    >= 20 over the initial policy's. The run is a number of iterations, not a time, so that it is the same on every
    machine."""
    from newton_servo.evaluation.protocol import EvalConfig, evaluate_agent

    cfg = apply_overrides(TrainConfig(), {"algorithm": "apg", "env.num_envs": 64, "apg.horizon": 64,
                                          "iterations": 100, "save_interval": 100})
    train_apg(cfg, tmp_path / "run", quiet=True)
    init = apply_overrides(cfg, {"iterations": 1, "apg.learning_rate": 0.0, "env.num_envs": 8, "apg.horizon": 2})
    train_apg(init, tmp_path / "initial", quiet=True)

    def reward(run):
        setup = agent_setup(str(run), "cpu")
        ecfg = EvalConfig(episodes=32, runs=1, seed=1000, task=setup.task)
        return evaluate_agent(setup.make_agent, setup.env_cfg, ecfg, progress=False)["metrics"]["reward"]["mean"]

    trained, initial = reward(tmp_path / "run"), reward(tmp_path / "initial")
    assert trained - initial >= 20.0, (trained, initial)


def test_the_gradient_health_report(tmp_path):
    """grad_check.py --policy: per horizon, the tape against finite differences along random directions, and the
    gradient's spread over seeds."""
    from newton_servo.cli.grad_check import main

    out = tmp_path / "health.json"
    assert main(["--policy", "--horizons", "4", "8", "--directions", "3", "--seeds", "2", "--num-envs", "4",
                 "--json", str(out)]) == 0
    import json

    rows = json.loads(out.read_text())["rows"]
    assert [r["horizon"] for r in rows] == [4, 8]
    for r in rows:
        assert r["directions_compared"] >= 1 and r["median_rel_error"] < 0.05
        assert r["grad_norm_mean"] > 0 and -1.0 <= r["seed_cosine"] <= 1.0


def test_lambda_returns_match_their_limits_and_stop_at_a_crash():
    """TD(lambda) of a window: lambda 1 is the discounted return to the window's end plus gamma^k V_T, lambda 0 the
    one-step target r_t + gamma V_{t+1}; a crash (alive 0 after step 2) ends every return that reaches it."""
    rng = np.random.default_rng(0)
    T, n, g = 5, 3, 0.9
    r, v = rng.normal(size=(T, n)), rng.normal(size=(T, n))
    alive = np.ones((T, n))
    mc = lambda_returns(r, alive, v, g, 1.0)
    for t in range(T):
        want = sum(g ** (k - t) * r[k] for k in range(t, T)) + g ** (T - t) * v[T - 1]
        np.testing.assert_allclose(mc[t], want)
    td = lambda_returns(r, alive, v, g, 0.0)
    np.testing.assert_allclose(td[:-1], r[:-1] + g * v[:-1])
    alive[2:, 0] = 0.0  # env 0 crashes into state 3
    cut = lambda_returns(r, alive, v, g, 1.0)
    np.testing.assert_allclose(cut[0, 0], r[0, 0] + g * r[1, 0] + g * g * r[2, 0])
    np.testing.assert_allclose(cut[:, 1:], mc[:, 1:])


def test_a_diverged_drone_leaves_the_policy_gradient_finite():
    """One environment starting from a non-finite state (a drone that diverged): its reward and its adjoints are
    dropped, the others' gradient stays, finite and equal to what it is with that drone at a finite start."""
    rollout = PolicyRollout(EnvConfig(num_envs=4), RolloutConfig(num_envs=4, horizon=8), (64, 64), "elu")
    rollout.set_parameters(actor_parameters(initial_actor(TrainConfig())))

    def grads(poison: bool):
        rollout.start(0)
        q = rollout.states[0].body_q.numpy()
        if poison:
            q[rollout.servo.drone_body, :3] = np.nan  # environment 0's drone
            rollout.states[0].body_q.assign(q)
        tape = rollout.record()
        tape.backward(loss=rollout.loss)
        out = rollout.parameter_grads()
        tape.zero()
        return out, rollout.terms.numpy().copy()

    clean, clean_terms = grads(False)
    poisoned, terms = grads(True)
    assert all(np.isfinite(g).all() for g in poisoned) and np.isfinite(terms).all()
    assert not terms[0].any() and np.allclose(terms[1:], clean_terms[1:])
    assert any(np.abs(g).max() > 0 for g in poisoned)
    assert not all(np.allclose(a, b) for a, b in zip(clean, poisoned, strict=True))  # env 0's share is gone


def test_the_alive_return_stops_at_each_crash():
    """`alive_return` (`apg.selection_key`): each environment's reward up to the step it crashed, as the environment
    would pay it; a drone sent down fast crashes inside the window and loses the rest of it, the others keep their
    whole window's reward (its terms' sum), which counts the fallen drone's steps after its crash too."""
    from newton_servo.rl.apg import _alive_return

    rollout = PolicyRollout(EnvConfig(num_envs=4), RolloutConfig(num_envs=4, horizon=16), (64, 64), "elu")
    rollout.set_parameters(actor_parameters(initial_actor(TrainConfig())))
    rollout.start(0)
    qd = rollout.states[0].body_qd.numpy()
    qd[rollout.servo.drone_body, 2] = -8.0  # environment 0's drone falls at 8 m/s
    rollout.states[0].body_qd.assign(qd)
    rollout.record()
    rewards = np.stack([r.numpy() for r in rollout.rewards])
    alive = np.stack([a.numpy() for a in rollout.alive[1:]])
    crash = int(np.argmin(alive[:, 0]))
    assert alive[crash, 0] == 0.0 and 0 < crash < 15 and alive[:, 1:].all()
    expected = [rewards[:crash, 0].sum()] + [rewards[:, e].sum() for e in range(1, 4)]
    assert _alive_return(rollout) == pytest.approx(np.mean(expected), rel=1e-5)
    window = rollout.terms.numpy().sum(axis=1)
    np.testing.assert_allclose(window[1:], expected[1:], rtol=1e-5)
    assert window[0] == pytest.approx(rewards[:, 0].sum(), rel=1e-5)  # the window's own return goes on counting
    assert abs(window[0] - expected[0]) > 1e-2  # the fallen drone's steps after its crash


@pytest.mark.parametrize("realism", ["ideal", "crazyflie"])
def test_a_held_crashed_drone_stays_at_rest_and_the_others_fly_as_before(realism):
    """`hold_crashed`: environment 0's drone, sent down fast, crashes inside the window; from the policy step after
    its crash to the window's end it stays where that step found it, at rest, so its later rewards are one constant;
    the other drones fly bit for bit as without the hold, and the actor's gradient stays finite; with the crazyflie
    preset's rotors, latencies and randomised vehicles too."""
    from newton_servo.config.presets import with_realism

    params = actor_parameters(initial_actor(TrainConfig()))
    env_cfg = with_realism(EnvConfig(num_envs=4), realism) if realism != "ideal" else EnvConfig(num_envs=4)

    def run(hold: bool) -> PolicyRollout:
        rollout = PolicyRollout(env_cfg, RolloutConfig(num_envs=4, horizon=24, hold_crashed=hold), (64, 64), "elu")
        rollout.set_parameters(params)
        rollout.start(0)
        qd = rollout.states[0].body_qd.numpy()
        qd[rollout.servo.drone_body, 2] = -8.0  # environment 0's drone falls at 8 m/s
        qd[rollout.servo.drone_body, 3:] = (30.0, 0.0, 40.0)  # and spins
        rollout.states[0].body_qd.assign(qd)
        tape = rollout.record()
        tape.backward(loss=rollout.loss)
        return rollout

    held, free = run(True), run(False)
    alive = np.stack([a.numpy() for a in held.alive])
    crash = int(np.argmin(alive[:, 0]))  # alive[crash] is the first 0: the drone crashed in step crash - 1
    assert 0 < crash < 20 and alive[:, 1:].all()
    np.testing.assert_array_equal(alive, np.stack([a.numpy() for a in free.alive]))
    dec, d = held.dec, held.servo.drone_body
    q = np.stack([s.body_q.numpy() for s in held.states])
    qd = np.stack([s.body_qd.numpy() for s in held.states])
    after = q[crash * dec + 1:, d]
    np.testing.assert_array_equal(after, np.broadcast_to(q[crash * dec, d], after.shape))
    assert not qd[crash * dec + 1:, d].any()
    free_q = np.stack([s.body_q.numpy() for s in free.states])
    assert np.abs(free_q[-1, d, :3] - q[-1, d, :3]).max() > 0.1  # flown on, the drone would have moved on
    others = [b for b in range(q.shape[1]) if b != d]
    np.testing.assert_array_equal(q[:, others], free_q[:, others])
    rewards = np.stack([r.numpy() for r in held.rewards])
    np.testing.assert_allclose(rewards[crash + 1:, 0], rewards[crash + 1, 0], rtol=1e-6)
    assert all(np.isfinite(g).all() for g in held.parameter_grads())


def test_the_critic_is_not_poisoned_by_a_diverged_return():
    """A non-finite target (a drone that diverged) is left out of the critic's fit; before, one froze SHAC's runs: the
    critic's values turned NaN, so did every actor gradient, and every update after was skipped."""
    from newton_servo.rl.critic import Critic

    critic = Critic(12, (16,), 1e-3, 0)
    rng = np.random.default_rng(0)
    obs, height, targets = rng.normal(size=(32, 12)), rng.normal(size=32), rng.normal(size=32)
    targets[3], targets[7] = np.nan, np.inf
    assert np.isfinite(critic.fit(obs, height, targets, 4))
    assert all(torch.isfinite(p).all() for p in critic.net.parameters())
    assert np.isnan(critic.fit(obs[:2], height[:2], np.full(2, np.nan), 4))  # nothing to fit


@pytest.mark.parametrize("realism", ["ideal", "crazyflie"])
def test_a_warm_up_window_leaves_the_run_as_it_would_have_been(realism):
    """`warm_up(seed)` (a window forward, backward and advanced, to compile the kernels outside the training clock)
    ends where `start(seed)` begins: the next two windows' terms and gradients are the same, bit for bit, with the
    crazyflie preset's latency rings, camera rate, noise and randomised vehicles too."""
    from newton_servo.config import replace
    from newton_servo.config.presets import with_realism

    params = actor_parameters(initial_actor(TrainConfig()))

    def windows(warm: bool):  # episodes of one window: every environment is re-drawn at each window's end
        cfg = with_realism(EnvConfig(num_envs=6), realism)
        cfg = replace(cfg, **{"sim.episode_length_s": 6 * cfg.sim.policy_dt_s})
        rollout = PolicyRollout(cfg, RolloutConfig(num_envs=6, horizon=6), (64, 64), "elu")
        rollout.set_parameters(params)
        if warm:
            rollout.warm_up(5)
        else:
            rollout.start(5)
        out = []
        for _ in range(2):
            tape = rollout.record()
            tape.backward(loss=rollout.loss)
            out.append((rollout.terms.numpy().copy(), rollout.parameter_grads()))
            tape.zero()
            assert rollout.advance().all()
        return out

    fresh, warmed = windows(False), windows(True)
    for (terms_a, grads_a), (terms_b, grads_b) in zip(fresh, warmed, strict=True):
        np.testing.assert_array_equal(terms_a, terms_b)
        for a, b in zip(grads_a, grads_b, strict=True):
            np.testing.assert_array_equal(a, b)
    assert any(np.abs(g).max() > 0 for g in fresh[1][1])
