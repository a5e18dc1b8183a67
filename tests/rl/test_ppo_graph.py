"""`GraphedPPO`: its update body is rsl-rl's PPO update (CPU), and the captured graph replays it (CUDA)."""

from __future__ import annotations

import copy
from functools import partial

import pytest
import torch
from rsl_rl.algorithms import PPO
from rsl_rl.models import MLPModel, RNNModel
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict

from newton_servo.rl.ppo_graph import GraphedPPO, gathered_once

NUM_ENVS, STEPS, OBS, CRIT, ACT = 64, 8, 12, 15, 4
GROUPS = {"actor": ["policy"], "critic": ["critic"]}
ALG = dict(num_learning_epochs=3, num_mini_batches=4, learning_rate=5e-4, desired_kl=0.01, schedule="adaptive",
           entropy_coef=0.0, clip_param=0.2, value_loss_coef=1.0, max_grad_norm=1.0)


def _obs(n: int, device: str) -> TensorDict:
    return TensorDict({"policy": torch.randn(n, OBS, device=device), "critic": torch.randn(n, CRIT, device=device)},
                      batch_size=[n])


def _build(cls, device: str, std_type: str = "scalar", **kw):
    torch.manual_seed(0)
    obs = _obs(NUM_ENVS, device)
    actor = MLPModel(obs, GROUPS, "actor", ACT, hidden_dims=(32, 32),
                     distribution_cfg={"class_name": "GaussianDistribution", "init_std": 1.0,
                                       "std_type": std_type}).to(device)
    critic = MLPModel(obs, GROUPS, "critic", 1, hidden_dims=(32, 32)).to(device)
    storage = RolloutStorage("rl", NUM_ENVS, STEPS, obs, [ACT], device)
    return cls(actor, critic, storage, device=device, **{**ALG, **kw})


def _updates_alike(ref, ours, updates: int = 3, loss_tol: tuple[float, float] = (1e-4, 1e-6),
                   params_tol: tuple[float, float] = (1e-5, 1e-6), entropy_change: bool = True) -> None:
    """`updates` updates of both on the same rollouts and permutations, with `entropy_change` the entropy weight
    changed before the last (and the learning rates compared): the same losses (rel, abs `loss_tol`) and networks
    (rtol, atol `params_tol`)."""
    for it in range(updates):
        if entropy_change and it == updates - 1:
            ref.entropy_coef = 0.01
            ours.set_entropy_coef(0.01)
        _fill_alike((ref, ours), it)
        torch.manual_seed(7 + it)
        losses_ref = ref.update()
        torch.manual_seed(7 + it)
        losses = ours.update()
        for k in ("value", "surrogate", "entropy"):
            assert losses[k] == pytest.approx(losses_ref[k], rel=loss_tol[0], abs=loss_tol[1]), (it, k)
        if entropy_change:
            assert ours.learning_rate == pytest.approx(ref.learning_rate, rel=1e-5)
        torch.testing.assert_close(_params(ours), _params(ref), rtol=params_tol[0], atol=params_tol[1])


def _fill(alg, seed: int) -> None:
    """A rollout of made-up transitions through the algorithm's own act / process_env_step / returns."""
    g = torch.Generator().manual_seed(seed)
    dev = alg.device
    with torch.inference_mode():
        for _ in range(STEPS):
            obs = TensorDict({"policy": torch.randn(NUM_ENVS, OBS, generator=g).to(dev),
                              "critic": torch.randn(NUM_ENVS, CRIT, generator=g).to(dev)}, batch_size=[NUM_ENVS])
            alg.act(obs)
            rewards = torch.randn(NUM_ENVS, generator=g).to(dev)
            dones = (torch.rand(NUM_ENVS, generator=g) < 0.05).to(dev)
            alg.process_env_step(obs, rewards, dones, {"time_outs": torch.zeros(NUM_ENVS, device=dev)})
        alg.compute_returns(obs)


def _fill_alike(algs, it: int) -> None:
    """The same rollout (same random draws) into each algorithm's storage."""
    for alg in algs:
        torch.manual_seed(100 + it)
        _fill(alg, it)


def _params(alg) -> torch.Tensor:
    return torch.cat([p.detach().flatten().cpu() for p in chain_params(alg)])


def chain_params(alg):
    return list(alg.actor.parameters()) + list(alg.critic.parameters())


def test_update_body_matches_rsl_rl_update_on_cpu():
    ref, ours = _build(PPO, "cpu"), _build(GraphedPPO, "cpu")
    assert not ours.graph_update  # rsl-rl's own update on a CPU
    assert torch.equal(_params(ref), _params(ours))
    for it in range(3):
        _fill_alike((ref, ours), it)
        torch.manual_seed(7 + it)
        losses_ref = ref.update()
        torch.manual_seed(7 + it)  # the same permutation as rsl-rl's generator draws
        ours.stage_inputs(torch.randperm(NUM_ENVS * STEPS))
        ours.set_learning_rate(ours.learning_rate)
        ours.update_body()
        losses = ours.finish_update()
        for k in ("value", "surrogate", "entropy"):
            assert losses[k] == pytest.approx(losses_ref[k], rel=1e-4, abs=1e-6), k
        assert ours.learning_rate == pytest.approx(ref.learning_rate, rel=1e-5)
        torch.testing.assert_close(_params(ours), _params(ref), rtol=1e-4, atol=1e-6)
    assert not torch.equal(_params(ref), _params(_build(PPO, "cpu")))  # the updates did change the networks


def test_the_compiled_cpu_update_gives_rsl_rls_update():
    """`compile_update` on a CPU (the graph's update body, its losses through TorchInductor's C++): three updates, and
    an entropy weight changed between them (a tensor, not a recompile), give rsl-rl's losses, learning rate and
    networks; a checkpoint of it resumes."""
    ref, ours = _build(PPO, "cpu"), _build(GraphedPPO, "cpu", compile_update=True)
    assert ours.compile_update and not ours.graph_update
    _updates_alike(ref, ours, params_tol=(1e-4, 1e-6))
    assert not torch.equal(_params(ref), _params(_build(PPO, "cpu")))
    other = _build(GraphedPPO, "cpu", compile_update=True)
    other.load(copy.deepcopy(ours.save()), None, strict=True)
    assert other.learning_rate == ours.learning_rate and torch.equal(_params(other), _params(ours))


def test_compile_update_is_refused_where_the_update_body_does_not_cover_the_configuration():
    with pytest.raises(ValueError, match="compile_update"):
        _build(GraphedPPO, "cpu", compile_update=True, normalize_advantage_per_mini_batch=True)


def test_a_training_config_with_compile_update_on_cuda_or_a_recurrent_model_is_refused_by_name():
    from newton_servo.config import ConfigError, EnvConfig
    from newton_servo.rl.train_config import PPOConfig, TrainConfig

    with pytest.raises(ConfigError, match="compile_update"):
        TrainConfig(env=EnvConfig(device="cuda:0"), ppo=PPOConfig(compile_update=True))
    with pytest.raises(ConfigError, match="rnn_type"):
        TrainConfig(ppo=PPOConfig(compile_update=True, rnn_type="gru"))
    assert TrainConfig(ppo=PPOConfig(compile_update=True)).ppo.compile_update


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_compile_update_is_refused_on_cuda():
    with pytest.raises(ValueError, match="compile_update"):
        _build(GraphedPPO, "cuda:0", compile_update=True)


def test_the_eager_update_gathering_once_is_rsl_rls_bit_for_bit():
    ref, ours = _build(PPO, "cpu"), _build(GraphedPPO, "cpu")
    assert ours.storage.mini_batch_generator.func is gathered_once
    for it in range(3):
        _fill_alike((ref, ours), it)
        torch.manual_seed(7 + it)
        losses_ref = ref.update()
        rng_ref = torch.get_rng_state()
        torch.manual_seed(7 + it)
        losses = ours.update()
        assert losses == losses_ref
        assert ours.learning_rate == ref.learning_rate
        assert torch.equal(_params(ours), _params(ref))
        assert torch.equal(torch.get_rng_state(), rng_ref)  # the same random draws: later rollouts sample alike
    assert not torch.equal(_params(ref), _params(_build(PPO, "cpu")))


def test_gathered_once_hands_rsl_rls_mini_batches_in_every_epoch():
    alg = _build(PPO, "cpu")
    _fill(alg, 0)
    torch.manual_seed(3)
    theirs = list(alg.storage.mini_batch_generator(4, 3))
    torch.manual_seed(3)
    ours = list(gathered_once(alg.storage, 4, 3))
    assert len(ours) == len(theirs) == 12
    for a, b in zip(ours, theirs, strict=True):
        assert torch.equal(a.observations["policy"], b.observations["policy"])
        assert torch.equal(a.actions, b.actions) and torch.equal(a.advantages, b.advantages)
        assert all(torch.equal(x, y) for x, y in zip(a.old_distribution_params, b.old_distribution_params, strict=True))
    assert ours[0] is ours[4] is ours[8]  # gathered in the first epoch, handed again


def test_checkpoint_is_device_neutral():
    alg = _build(GraphedPPO, "cpu")
    _fill(alg, 0)
    alg.update()
    saved = alg.save()
    for g in saved["optimizer_state_dict"]["param_groups"]:
        assert isinstance(g["lr"], float) and g["capturable"] is False
    for s in saved["optimizer_state_dict"]["state"].values():
        assert s["step"].device.type == "cpu"
    other = _build(GraphedPPO, "cpu")
    other.load(copy.deepcopy(saved), None, strict=True)
    assert torch.equal(_params(other), _params(alg))
    _fill(other, 1)
    other.update()  # an optimiser loaded from the checkpoint steps


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_graph_replays_the_eager_update():
    eager = _build(GraphedPPO, "cuda:0", graph_update=False)
    graphed = _build(GraphedPPO, "cuda:0")
    assert graphed.graph_update and not eager.graph_update
    # 0: warm-up (eager), 1: capture + replay, 2-3: replays
    _updates_alike(eager, graphed, 4, (1e-3, 1e-5), (1e-3, 1e-5), entropy_change=False)
    assert graphed.graph_captured
    saved = graphed.save()  # and a graphed run's checkpoint loads on the CPU
    cpu = _build(GraphedPPO, "cpu")
    cpu.load(copy.deepcopy(saved), None, strict=True)
    _fill(cpu, 9)
    cpu.update()


@pytest.mark.parametrize("std_type", ["scalar", "log"])
def test_the_fused_losses_give_rsl_rls_update(std_type):
    """`fused_losses` (the mini-batch's losses and their gradients in two Warp kernels): three updates, an entropy
    weight changed before the third, give rsl-rl's losses, learning rate and networks to float32 rounding (the
    kernels' ties and clipping: tests/kernels/test_ppo_loss.py)."""
    build = partial(_build, device="cpu", std_type=std_type, entropy_coef=0.005)
    ref, ours = build(PPO), build(GraphedPPO, fused_losses=True)
    assert ours.fused_losses and not ours.graph_update
    _updates_alike(ref, ours, params_tol=(1e-5, 1e-6))
    assert ref.learning_rate != ALG["learning_rate"]  # the adaptive rule stepped
    assert not torch.equal(_params(ref), _params(build(PPO)))


def test_fused_losses_fall_back_to_rsl_rls_update_where_they_do_not_cover_the_configuration():
    assert _build(GraphedPPO, "cpu", fused_losses=True).fused_losses
    assert not _build(GraphedPPO, "cpu", fused_losses=True, normalize_advantage_per_mini_batch=True).fused_losses
    assert not _build(GraphedPPO, "cpu", fused_losses=True, compile_update=True).fused_losses
    torch.manual_seed(0)
    obs = _obs(NUM_ENVS, "cpu")
    rnn = dict(rnn_type="gru", rnn_hidden_dim=8)
    actor = RNNModel(obs, GROUPS, "actor", ACT, hidden_dims=(16,), **rnn,
                     distribution_cfg={"class_name": "GaussianDistribution", "init_std": 1.0})
    critic = RNNModel(obs, GROUPS, "critic", 1, hidden_dims=(16,), **rnn)
    storage = RolloutStorage("rl", NUM_ENVS, STEPS, obs, [ACT], "cpu")
    assert not GraphedPPO(actor, critic, storage, device="cpu", fused_losses=True, **ALG).fused_losses


def test_a_resumed_fused_update_starts_from_the_checkpoints_learning_rate():
    alg = _build(GraphedPPO, "cpu", fused_losses=True)
    _fill(alg, 0)
    alg.update()
    assert alg.learning_rate != ALG["learning_rate"]
    other = _build(GraphedPPO, "cpu", fused_losses=True)
    other.load(copy.deepcopy(alg.save()), None, strict=True)
    assert other.learning_rate == pytest.approx(alg.learning_rate)
    _fill_alike((alg, other), 1)
    for a in (alg, other):
        torch.manual_seed(5)
        a.update()
    assert other.learning_rate == pytest.approx(alg.learning_rate)
    torch.testing.assert_close(_params(other), _params(alg))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_graph_with_the_fused_losses_replays_rsl_rls_update():
    """The captured update with `fused_losses` (its Warp kernels inside the torch graph) against rsl-rl's own update on
    the same card: warm-up, capture and replays, an entropy weight changed before the last."""
    ref = _build(PPO, "cuda:0")
    graphed = _build(GraphedPPO, "cuda:0", fused_losses=True)
    assert graphed.graph_update and graphed.fused_losses
    _updates_alike(ref, graphed, 5, (1e-3, 1e-5), (1e-3, 1e-5))
    assert graphed.graph_captured


def test_the_training_config_hands_fused_losses_to_the_algorithm():
    from newton_servo.rl.train_config import PPOConfig

    assert PPOConfig().to_rsl_rl(10)["algorithm"]["fused_losses"] is True
    assert PPOConfig(fused_losses=False).to_rsl_rl(10)["algorithm"]["fused_losses"] is False
