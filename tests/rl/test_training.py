"""Training: curriculum schedule, every curriculum and observation variant, resume, checkpoints (SPEC 5)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from newton_servo.config import TaskParams, apply_overrides
from newton_servo.rl.curriculum import CurriculumConfig, progress, task_params
from newton_servo.rl.logger import episode_means
from newton_servo.rl.train_config import run_done
from newton_servo.rl.train import train
from newton_servo.rl.train_config import TrainConfig


def tiny(**over) -> TrainConfig:
    base = {"env.num_envs": 16, "iterations": 2, "ppo.num_steps_per_env": 8, "save_interval": 1}
    base.update(over)
    return apply_overrides(TrainConfig(), base)


@pytest.mark.parametrize("kind", ["direct", "visual", "dynamics", "joint"])
def test_schedule_values_against_spec(kind):
    cfg = CurriculumConfig(kind=kind)
    final = TaskParams()
    easy = {"target_max_depth_m": 2.0, "target_max_lateral_m": 0.20, "target_max_vertical_m": 0.10,
            "action_limit": 0.35, "moment_scale_nm": 0.0015, "smoothing_alpha": 0.50}
    visual = {"target_max_depth_m", "target_max_lateral_m", "target_max_vertical_m"}
    dynamics = {"action_limit", "moment_scale_nm", "smoothing_alpha"}
    moved = {"direct": set(), "visual": visual, "dynamics": dynamics, "joint": visual | dynamics}[kind]
    for p in (0.0, 0.5, 1.0):
        got = task_params(cfg, p)
        for name, e in easy.items():
            f = getattr(final, name)
            want = e + p * (f - e) if name in moved else f
            assert getattr(got, name) == pytest.approx(want)
    # p rises linearly over the first 60% of the iterations, then stays at 1; Direct is always at 1
    if kind == "direct":
        assert progress(cfg, 0, 100) == 1.0
    else:
        assert progress(cfg, 0, 100) == 0.0
        assert progress(cfg, 30, 100) == pytest.approx(0.5)
        assert progress(cfg, 60, 100) == 1.0 and progress(cfg, 99, 100) == 1.0


def test_spec_values_at_half_progress():
    p = task_params(CurriculumConfig(kind="joint"), 0.5)
    assert (p.target_max_depth_m, p.target_max_lateral_m, p.target_max_vertical_m) == pytest.approx((3.5, 0.85, 0.55))
    assert (p.action_limit, p.moment_scale_nm, p.smoothing_alpha) == pytest.approx((0.675, 0.00225, 0.30))


@pytest.mark.parametrize("kind,obs", [("direct", "full"), ("visual", "no_depth"), ("dynamics", "no_proprio"),
                                      ("joint", "state_only"), ("visual", "full"), ("direct", "no_depth"),
                                      ("joint", "no_proprio"), ("dynamics", "state_only")])
def test_two_iterations_every_curriculum_and_variant(tmp_path, kind, obs):
    cfg = tiny(**{"curriculum.kind": kind, "env.obs": obs})
    runner = train(cfg, tmp_path / "run", quiet=True)
    assert runner.current_learning_iteration == 2
    assert len(runner.history) == 2
    assert all(np.isfinite(r["Loss/value"]) for r in runner.history)
    for name in ("config.json", "curves.csv", "model_1.pt", "model_2.pt", "policy.onnx", "policy.pt"):
        assert (tmp_path / "run" / name).is_file(), name
    assert list((tmp_path / "run").glob("events.out.tfevents.*"))
    assert not [p.name for p in (tmp_path / "run").iterdir() if p.name.startswith(".")]  # no temporary left


def test_tensorboard_holds_every_iterations_scalars_as_the_curves(tmp_path):
    """The run's TensorBoard events (written as one event an iteration) hold each scalar once per iteration, with the
    values of the run's history (`curves.csv`), the curriculum's fields among them."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    runner = train(tiny(**{"iterations": 3, "curriculum.kind": "visual"}), tmp_path / "run", quiet=True)
    events = EventAccumulator(str(tmp_path / "run"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"Loss/value", "Loss/surrogate", "Loss/learning_rate", "Perf/total_fps", "Curriculum/progress",
            "Curriculum/target_max_depth_m", "Policy/mean_std"} <= tags
    for tag, column in (("Loss/value", "Loss/value"), ("Curriculum/progress", "progress"),
                        ("Perf/collection_time", "collect_s")):
        scalars = events.Scalars(tag)
        assert [e.step for e in scalars] == [0, 1, 2]
        np.testing.assert_allclose([e.value for e in scalars], [r[column] for r in runner.history], rtol=1e-6)


def test_onnx_policy_is_one_self_contained_file(tmp_path):
    import onnx
    import onnx.reference

    runner = train(tiny(), tmp_path / "run", quiet=True)
    moved = tmp_path / "elsewhere" / "p.onnx"  # a copy of the file alone must still carry its weights
    moved.parent.mkdir()
    moved.write_bytes((tmp_path / "run" / "policy.onnx").read_bytes())
    model = onnx.load(str(moved))
    onnx.checker.check_model(model)
    obs = np.linspace(-1.0, 1.0, 12, dtype=np.float32)[None]
    (got,) = onnx.reference.ReferenceEvaluator(model).run(None, {model.graph.input[0].name: obs})
    policy = runner.alg.get_policy().as_onnx(verbose=False).to("cpu").eval()
    with torch.no_grad():
        want = policy(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_resume_continues_iteration_and_progress(tmp_path):
    run = tmp_path / "run"
    cfg = tiny(**{"iterations": 4, "curriculum.kind": "visual", "curriculum.ramp_fraction": 1.0})
    first = train(apply_overrides(cfg, {"iterations": 4}), run, quiet=True, on_runner=_stop_after(2))
    assert first.current_learning_iteration == 2
    assert not (run / "policy.onnx").exists()  # a run stopped early exports nothing a study would take as final
    assert not run_done(run)
    resumed = train(cfg, run, resume=True, quiet=True)
    assert resumed.current_learning_iteration == 4
    assert (run / "policy.onnx").is_file() and run_done(run)
    assert [r["iteration"] for r in resumed.history] == [1, 2, 3, 4]
    assert [r["progress"] for r in resumed.history] == pytest.approx([0.0, 0.25, 0.5, 0.75])


def _stop_after(n):
    def hook(runner):
        runner.iteration_hooks.append(lambda r, it: setattr(r, "stop_requested", it >= n))
    return hook


def test_refuses_to_overwrite_a_run(tmp_path):
    from newton_servo.runio import RunError

    train(tiny(**{"iterations": 1}), tmp_path / "run", quiet=True)
    with pytest.raises(RunError, match="already holds a run"):
        train(tiny(**{"iterations": 1}), tmp_path / "run", quiet=True)


def test_checkpoint_loads_and_acts(tmp_path):
    from newton_servo.control.agents import PolicyAgent
    from newton_servo.evaluation.protocol import EvalConfig, evaluate_agent

    cfg = tiny(**{"env.obs": "no_depth"})
    train(cfg, tmp_path / "run", quiet=True)
    agent = PolicyAgent(tmp_path / "run" / "model_2.pt", "cpu")
    assert agent.num_obs == 11
    obs = {"policy": torch.zeros(3, 11)}
    from tensordict import TensorDict

    act = agent(TensorDict(obs, batch_size=[3]), None)
    assert act.shape == (3, 4) and torch.isfinite(act).all()
    res = evaluate_agent(lambda env: agent, cfg.env, EvalConfig(episodes=4, runs=1), progress=False)
    assert res["metrics"]["episode_length"]["mean"] > 0
    scripted = torch.jit.load(str(tmp_path / "run" / "policy.pt"))
    torch.testing.assert_close(scripted(obs["policy"]), agent.actor(TensorDict(obs, batch_size=[3])))


def test_episode_means_average_over_steps_with_finished_episodes():
    keys = ("Metrics/a", "Metrics/b", "Metrics/has_episodes")
    logs = episode_means(keys, [6.0, 3.0, 3.0], 8)  # 3 of 8 steps had finished episodes
    assert logs == pytest.approx({"Metrics/a": 2.0, "Metrics/b": 1.0, "Metrics/has_episodes": 3 / 8})
    empty = episode_means(keys, [0.0, 0.0, 0.0], 8)
    assert math.isnan(empty["Metrics/a"]) and math.isnan(empty["Metrics/b"]) and empty["Metrics/has_episodes"] == 0.0


CALM = {"reset.lin_vel_range_mps": 0.0, "reset.yaw_range_rad": 0.0, "task.smoothing_alpha": 0.0,
        "sim.episode_length_s": 1.0}  # 50-step episodes of drones that hover


def first_time_outs(env, steps: int) -> np.ndarray:
    """The step (1-based) at which each environment first timed out while hovering (-1: none)."""
    hover = torch.zeros(env.num_envs, 4)
    hover[:, 0] = env.hover_action
    first = np.full(env.num_envs, -1)
    for k in range(steps):
        timed_out = env.step(hover)[3]["time_outs"].numpy() > 0.5
        first[(first < 0) & timed_out] = k + 1
    return first


def test_random_episode_starts_spread_the_first_time_outs():
    from conftest import make_env
    from newton_servo.rl.runner import randomize_episode_lengths

    together = first_time_outs(make_env(64, **CALM), 50)
    assert (together == 50).all()  # all at once, one episode length after the reset
    env = make_env(64, **CALM)
    torch.manual_seed(0)
    randomize_episode_lengths(env)
    spread = first_time_outs(env, 50)
    assert (spread > 0).all() and len(set(spread.tolist())) >= 25  # every one within an episode, at many steps
    assert spread.min() <= 5 and spread.max() >= 45


@pytest.mark.parametrize("flag", [False, True])
def test_training_honours_init_at_random_ep_len(tmp_path, flag):
    """10-step episodes, one iteration of 8 steps: only random starts let episodes reach their time limit."""
    cfg = tiny(**{"init_at_random_ep_len": flag, "env.sim.episode_length_s": 0.2, "iterations": 1})
    row = train(cfg, tmp_path / "run", quiet=True).history[0]
    time_outs = row["Episode_Termination/time_out"] if row["Metrics/has_episodes"] > 0 else 0.0
    assert (time_outs > 0) == flag
