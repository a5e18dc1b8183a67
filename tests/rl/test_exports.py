"""A run's files: the exported policies compute the checkpoint's actor (under onnxruntime and torch.jit.load), the
checkpoint holds only what `torch.load(weights_only=True)` builds, and no file names a path of the machine."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest
import torch
from machine_paths import absolute_paths, paths_in
from reference import FIXTURES, RUN
from tensordict import TensorDict

from newton_servo.config import apply_overrides
from newton_servo.control.agents import PolicyAgent
from newton_servo.rl.train import train
from newton_servo.rl.train_config import TrainConfig

PLAIN = (dict, list, tuple, str, int, float, bool, type(None), torch.Tensor)
"""What a checkpoint may hold (state dicts are OrderedDicts; optimizer betas tuples, unset options None)."""


@pytest.fixture(scope="module")
def fresh_run(tmp_path_factory) -> pathlib.Path:
    """A tiny run trained to its end by today's code, observation normalisation on (the exports must carry it)."""
    run = tmp_path_factory.mktemp("exports") / "run"
    cfg = apply_overrides(TrainConfig(), {"env.num_envs": 16, "iterations": 2, "ppo.num_steps_per_env": 8,
                                          "save_interval": 1, "ppo.obs_normalization": True})
    train(cfg, run, quiet=True)
    return run


def observations(n: int = 1000, seed: int = 0) -> np.ndarray:
    """(n, 12) float32 observations drawn around those of the reference trace (per column: a normal of its mean and
    std), one row in ten at 10x the trace's largest magnitude of each column, signs random."""
    trace = np.load(FIXTURES / "trace_default.npz")["policy"].reshape(-1, 12)
    rng = np.random.default_rng(seed)
    obs = rng.normal(trace.mean(0), np.maximum(trace.std(0), 0.05), (n, 12))
    large = rng.random(n) < 0.1
    obs[large] = 10.0 * np.abs(trace).max(0) * rng.choice([-1.0, 1.0], (int(large.sum()), 12))
    return obs.astype(np.float32)


def torch_actions(agent: PolicyAgent, obs: np.ndarray) -> np.ndarray:
    """The evaluation's actions: the PolicyAgent's deterministic mean actor (normaliser included)."""
    with torch.no_grad():
        return agent(TensorDict({"policy": torch.from_numpy(obs)}, batch_size=[len(obs)]), None).numpy()


@pytest.mark.parametrize("which", ["fixture", "fresh"])
def test_exports_give_the_checkpoint_actors_actions(which, request):
    import onnxruntime

    run = RUN if which == "fixture" else request.getfixturevalue("fresh_run")
    agent = PolicyAgent(run / "model_2.pt", "cpu")
    assert agent.num_obs == 12
    obs = observations()
    want = torch_actions(agent, obs)
    assert want.shape == (1000, 4) and np.isfinite(want).all()

    session = onnxruntime.InferenceSession(str(run / "policy.onnx"), providers=["CPUExecutionProvider"])
    (inp,), (out,) = session.get_inputs(), session.get_outputs()
    assert (inp.name, inp.shape[1], inp.type, out.name, out.shape[1]) == ("obs", 12, "tensor(float)", "actions", 4)
    (got_onnx,) = session.run(None, {"obs": obs})
    np.testing.assert_allclose(got_onnx, want, rtol=2e-6, atol=1e-5)  # a few float32 ulps: the large inputs give actions ~30

    scripted = torch.jit.load(str(run / "policy.pt"))
    with torch.no_grad():
        got_jit = scripted(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(got_jit, want, rtol=2e-6, atol=1e-5)


def test_exports_carry_the_observation_normaliser(fresh_run):
    """Normalisation statistics away from (0, 1) change the action: the exports must apply them, not skip them."""
    agent = PolicyAgent(fresh_run / "model_2.pt", "cpu")
    norm = agent.actor.obs_normalizer
    assert not torch.allclose(norm._mean, torch.zeros_like(norm._mean))
    obs = observations(50, seed=1)
    with torch.no_grad():
        unnormalised = agent.actor.mlp(torch.from_numpy(obs)).numpy()
    scripted = torch.jit.load(str(fresh_run / "policy.pt"))
    with torch.no_grad():
        got = scripted(torch.from_numpy(obs)).numpy()
    assert np.abs(got - unnormalised).max() > 1e-3
    np.testing.assert_allclose(got, torch_actions(agent, obs), rtol=2e-6, atol=1e-5)


def test_fresh_checkpoint_holds_only_tensors_and_plain_data(fresh_run):
    data = torch.load(fresh_run / "model_2.pt", weights_only=True)
    assert {"actor_state_dict", "critic_state_dict", "optimizer_state_dict", "iter", "infos"} <= set(data)

    def walk(x, where):
        assert isinstance(x, PLAIN), f"{where}: {type(x).__name__}"
        if isinstance(x, dict):
            for k, v in x.items():
                assert isinstance(k, (str, int)), f"{where}: key {k!r}"
                walk(v, f"{where}/{k}")
        elif isinstance(x, (list, tuple)):
            for i, v in enumerate(x):
                walk(v, f"{where}[{i}]")

    walk(data, "")
    assert data["infos"]["newton_servo"]["num_obs"] == 12


@pytest.mark.parametrize("name", ["policy.onnx", "policy.pt", "model_2.pt", "curves.csv", "scene.usda"])
def test_fresh_run_files_name_no_machine_path(fresh_run, name):
    assert absolute_paths(fresh_run / name) == []


def test_fresh_run_config_names_no_machine_path_but_its_command(fresh_run):
    """config.json apart from its "command": the config, its scene (relative to the repository or the run), git."""
    config = json.loads((fresh_run / "config.json").read_text())
    config.pop("command")
    assert paths_in(json.dumps(config).encode()) == []


def test_fresh_run_config_names_no_machine_path(fresh_run):
    assert absolute_paths(fresh_run / "config.json") == []


@pytest.mark.parametrize("name", ["policy.onnx", "policy.pt"])
def test_fixture_exports_name_no_machine_path(name):
    assert absolute_paths(RUN / name) == []


def test_path_finder_sees_paths_in_compressed_zip_members(tmp_path):
    import zipfile

    with zipfile.ZipFile(tmp_path / "a.zip", "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("archive/x.debug_pkl", b"\x80\x02X\x10\x00\x00\x00/home/me/lib.py" * 4)
    assert b"/home/" not in (tmp_path / "a.zip").read_bytes()  # compressed: invisible in the raw bytes
    assert absolute_paths(tmp_path / "a.zip") == ["archive/x.debug_pkl: /home/me/lib.py"]
    (tmp_path / "b.txt").write_text('{"scene": "scenes/servo.usda", "checkpoint": "model_2.pt"}')
    assert absolute_paths(tmp_path / "b.txt") == []
