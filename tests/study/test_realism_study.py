"""The realism study: which runs, tunings and evaluations exist for given seeds and sweeps; how each condition is
modelled (a mass error keeps the maximum thrust and the controllers' hover assumption nominal); the report's rules
on made-up numbers; and the pipeline end to end at tiny sizes, resumable, with --report-only from the files."""

from __future__ import annotations

import dataclasses
import json
import pathlib
import subprocess
import sys
import zlib

import numpy as np
import pytest

from newton_servo.cli import run_main
from newton_servo.cli.realism_study import main
from newton_servo.config.presets import PRESETS
from newton_servo.study.jobs import EPISODE_SET_SEED
from newton_servo.study.realism import (
    AGENTS,
    PPO_IDEAL,
    PPO_PRESET,
    Agent,
    Condition,
    RealismConfig,
    RealismEval,
    condition_name,
    conditions,
    eval_jobs,
    eval_path,
    make_condition,
    runs_and_seed,
    train_study,
    training_runs,
)

M0, RHO0, TAU0 = 0.027, 1.9, 0.072
"""The default scene's mass [kg], thrust-to-weight ratio and motor time constant [s]."""
TINY = ["--seeds", "1", "--budget", "768", "--num-envs", "32", "--episodes", "2", "--device", "cpu",
        "--sweeps", "cue_latency=2", "motor_tau=0.05", "wind=1", "mass=1.1",
        "--tune-population", "4", "--tune-generations", "1", "--tune-episodes", "2"]


def test_the_default_study_meets_every_condition_once_with_every_agent():
    cfg = RealismConfig(seeds=3)
    conds = conditions(cfg)
    assert conds[:2] == ["ideal", "crazyflie"] and len(conds) == len(set(conds)) == 2 + 4 + 5 + 5 + 4
    assert "cue_latency_0" not in conds and "mass_1" not in conds  # these are the ideal condition, evaluated once
    assert "wind_0" in conds and "motor_tau_0.072" in conds  # drag alone, and the rotors at the Crazyflie's lag
    jobs = eval_jobs(cfg)
    assert len(jobs) == len({eval_path(cfg, j) for j in jobs}) == len(conds) * (2 * 3 + 4)
    names = sorted(j.name for j in jobs if j.condition == "wind_1.5")
    assert names == sorted([f"ppo-{p}-s{s}" for p in ("ideal", "crazyflie") for s in range(3)]
                           + [f"classical{d}-{g}" for d in ("2d", "3d") for g in ("frozen", "retuned")])
    runs = training_runs(cfg)
    assert {p: [r.name for r in rs] for p, rs in runs.items()} == {
        p: ["visual-full-s0", "visual-full-s1", "visual-full-s2"] for p in ("ideal", "crazyflie")}
    study = train_study(cfg, "crazyflie")
    assert study.realism == "crazyflie" and pathlib.Path(study.out).name == "train_crazyflie" and study.seeds == 3


def test_the_sweeps_choose_the_conditions_and_every_agent_meets_the_same_episodes():
    cfg = RealismConfig(seeds=2, sweeps=(("wind", (1.0, 2.0)), ("cue_latency", (0.0, 3.0))))
    assert conditions(cfg) == ["ideal", "crazyflie", "wind_1", "wind_2", "cue_latency_3"]
    assert conditions(RealismConfig(sweeps=())) == ["ideal", "crazyflie"]
    assert runs_and_seed(cfg, RealismEval(PPO_PRESET, "wind_1", 1)) == (1, EPISODE_SET_SEED + 1)  # seed k: set k
    assert runs_and_seed(cfg, RealismEval(AGENTS[5], "wind_1")) == (2, EPISODE_SET_SEED)  # run k: set k
    same = RealismEval(PPO_IDEAL, "ideal", 1), RealismEval(PPO_PRESET, "wind_2", 1)
    assert runs_and_seed(cfg, same[0]) == runs_and_seed(cfg, same[1])


def test_each_sweep_changes_one_factor_from_ideal():
    assert make_condition("ideal", TAU0) == Condition("ideal")
    assert make_condition("crazyflie", TAU0) == Condition("crazyflie", preset="crazyflie")
    lat = make_condition("cue_latency_3", TAU0)
    assert (lat.preset, lat.env_changes) == ("ideal", (("timing.cue_latency_steps", 3),))
    tau = dict(make_condition("motor_tau_0.1", TAU0).env_changes)
    assert tau["vehicle.actuator"] == "rotors" and tau["randomization.motor_tau_scale"] == (0.1 / TAU0, 0.1 / TAU0)
    wind = make_condition("wind_1.5", TAU0)
    assert dict(wind.env_changes) == {"air.drag_linear_n_s_m": PRESETS["crazyflie"]["air.drag_linear_n_s_m"],
                                      "air.wind_speed_max_mps": 1.5}  # no gusts
    assert make_condition("mass_1.2", TAU0).env_changes == (("randomization.mass_scale", (1.2, 1.2)),)
    assert condition_name("mass", 1.0) == condition_name("cue_latency", 0) == "ideal"
    assert condition_name("motor_tau", 0.072) == "motor_tau_0.072"


def test_a_mass_error_keeps_the_thrust_and_every_hover_assumption_nominal():
    """The mass sweep's vehicle is heavier in the physics, while the thrust at full action (rho m0 g) and the hover
    action the controllers assume (2 / rho - 1) stay those of the nominal vehicle; the motor-lag sweep's time
    constants are the value."""
    from newton_servo.control.agents import make_classical
    from newton_servo.sim.env import ServoEnv
    from newton_servo.study.realism_run import condition, condition_env

    cfg = RealismConfig()
    env = ServoEnv(dataclasses.replace(condition_env(cfg, condition("mass_1.2")), num_envs=2))
    sv = env.servo
    mass = env.model.body_mass.numpy()[sv.drone_body :: sv.bodies_per_world]
    np.testing.assert_allclose(mass, 1.2 * M0, rtol=1e-6)
    assert sv.mass_kg == pytest.approx(M0) and sv.scene.thrust_to_weight == pytest.approx(RHO0)  # T_max = rho m0 g
    assert make_classical("classical3d", env).controller.a_hover == pytest.approx(2.0 / RHO0 - 1.0)
    lag = ServoEnv(dataclasses.replace(condition_env(cfg, condition("motor_tau_0.15")), num_envs=2))
    np.testing.assert_allclose(lag.realism.vehicle.numpy()["tau_fall_s"], 0.15, rtol=1e-6)


@pytest.mark.parametrize("argv, needle", [
    (["--sweeps", "gravity=1"], "expected FACTOR=V"),
    (["--sweeps", "wind=fast"], "expected numbers"),
    (["--sweeps", "cue_latency=1.5"], "not a valid value"),
    (["--sweeps", "wind=1,1"], "distinct values"),
    (["--sweeps", "mass=0"], "not a valid value"),
])
def test_bad_input_is_refused_and_nothing_is_written(argv, needle, tmp_path, capsys):
    out = tmp_path / "realism"
    try:
        code = run_main(main, argv + ["--device", "cpu", "--out", str(out)])
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    assert code == 2 and needle in capsys.readouterr().err and not out.exists()


REWARD = {  # (agent key, condition) -> mean reward; everything else 90
    ("ppo-ideal", "crazyflie"): 60.0, ("ppo-ideal", "cue_latency_2"): 70.0, ("ppo-ideal", "cue_latency_4"): 40.0,
    ("ppo-ideal", "wind_2"): 50.0, ("ppo-crazyflie", "crazyflie"): 85.0, ("ppo-crazyflie", "ideal"): 89.5,
    ("classical2d-frozen", "crazyflie"): 10.0, ("classical2d-retuned", "crazyflie"): 80.0,
}


def write_made_up(cfg: RealismConfig) -> None:
    """An evaluation file for every evaluation of `cfg`, with the rewards of REWARD (a little noise per run),
    success 0.5, and survival 1 but for Classical 2D's with its frozen gains in the strongest wind (0.5)."""
    for job in eval_jobs(cfg):
        runs, seed = runs_and_seed(cfg, job)
        ks = range(runs) if job.agent.classical else [job.seed]
        rng = np.random.default_rng([zlib.crc32(job.name.encode()), zlib.crc32(job.condition.encode())])
        reward = [REWARD.get((job.agent.key, job.condition), 90.0) + 0.2 * rng.standard_normal() for _ in ks]
        survival = 0.5 if (job.agent.key, job.condition) == ("classical2d-frozen", "wind_2") else 1.0
        metrics = {"reward": reward, "success": [0.5] * len(reward), "survival": [survival] * len(reward)}
        path = eval_path(cfg, job)
        path.parent.mkdir(parents=True, exist_ok=True)
        summary = {m: {"mean": float(np.mean(v)), "runs": v} for m, v in metrics.items()}
        path.write_text(json.dumps({"config": {"eval": {"episodes": cfg.episodes, "runs": runs, "seed": seed}},
                                    "metrics": summary}))


def test_the_report_answers_by_its_rules(tmp_path):
    from newton_servo.study.realism_report import Results, break_point, buys_back, write_outputs

    cfg = RealismConfig(out=str(tmp_path), seeds=3, sweeps=(("cue_latency", (1.0, 2.0, 4.0)), ("wind", (1.0, 2.0))))
    write_made_up(cfg)
    res = Results(cfg)
    lat = break_point(res, cfg, PPO_IDEAL, "cue_latency")
    assert lat[:2] == (2.0, 0.5) and "lower" in lat[2].reason  # -22 %: beyond the 10 % bound, shown
    assert break_point(res, cfg, PPO_IDEAL, "wind")[:2] == (2.0, 1.0)
    assert break_point(res, cfg, PPO_PRESET, "cue_latency") is None  # its rewards do not move
    assert "survival 0.5 < 0.97" in break_point(res, cfg, Agent("classical2d", "frozen"), "wind")[2].reason
    assert buys_back(res, PPO_IDEAL, PPO_PRESET)[0] == "holds"  # 85 > 60 under the preset, 89.5 within 2 % of 90
    assert buys_back(res, Agent("classical3d", "frozen"), Agent("classical3d", "retuned"))[0] == "not shown"
    answers = write_outputs(cfg, {})
    assert answers[0].startswith("breaks first: cue latency") and "at 2 (0.50 of its sweep's range" in answers[0]
    assert answers[1].startswith("preset training buys it back: holds")
    report = (tmp_path / "REPORT.md").read_text()
    assert "## Answers" in report and "BREAK_DROP_PCT = 10" in report and "![cue latency" in report
    rows = (tmp_path / "realism.csv").read_text().splitlines()
    assert len(rows) == 1 + len(AGENTS) * (2 + 3 + 2) and rows[0].startswith("agent,condition,factor,value,runs")
    assert all((tmp_path / f"sweep_{f}.png").read_bytes()[:4] == b"\x89PNG" for f in ("cue_latency", "wind"))


@pytest.mark.slow
def test_the_study_end_to_end_resumes_and_reports_from_its_files(tmp_path, repo_root):
    from newton_servo.config import file_sha256
    from newton_servo.control.agents import load_gains
    from newton_servo.runio import RunError
    from newton_servo.study.driver import check_run_settings
    from newton_servo.study.jobs import VISUAL, run_dir

    out = tmp_path / "realism"
    argv = TINY + ["--out", str(out)]
    assert run_main(main, argv + ["--stop-after", "0.0001"]) == 75  # a part that starts nothing: work left
    assert not (out / "REPORT.md").exists() and not list(out.glob("evals/*.json"))
    assert run_main(main, argv) == 0
    for name in ("REPORT.md", "realism.md", "realism.csv", *(f"sweep_{f}.png" for f in ("cue_latency", "motor_tau",
                                                                                          "wind", "mass"))):
        assert (out / name).stat().st_size > 0, name
    evals = sorted(out.glob("evals/*.json"))
    assert len(evals) == 6 * 6  # ideal, crazyflie and one value of each sweep; two policies and four controllers
    assert {k: load_gains(k, out / "retuned_gains.json") for k in ("classical2d", "classical3d")}
    cfg = RealismConfig(out=str(out), seeds=1, budget_env_steps=768, num_envs=32)
    runs = {p: run_dir(train_study(cfg, p), VISUAL.run(0)) for p in ("ideal", "crazyflie")}
    saved = {p: json.loads((r / "config.json").read_text())["train"]["env"] for p, r in runs.items()}
    assert saved["ideal"]["vehicle"]["actuator"] == "ideal" and saved["crazyflie"]["vehicle"]["actuator"] == "rotors"
    assert saved["crazyflie"]["scene"]["sha256"] == file_sha256(pathlib.Path(repo_root) / "scenes" / "crazyflie.usda")
    record = json.loads((out / "evals" / "classical3d-frozen__mass_1.1.json").read_text())["config"]["env"]
    assert record["randomization"]["mass_scale"] == [1.1, 1.1] and record["vehicle"]["actuator"] == "ideal"
    made = [*evals, *out.glob("train_*/runs/*/model_*.pt"), out / "retuned_gains.json"]
    stamps = {p: p.stat().st_mtime_ns for p in made}
    timing = (out / "timing.json").read_text()
    assert run_main(main, argv) == 0  # again: nothing trained, tuned or evaluated
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps and (out / "timing.json").read_text() == timing
    with pytest.raises(RunError, match="flight-realism"):  # a run of another preset is not taken for this one's
        check_run_settings(dataclasses.replace(train_study(cfg, "crazyflie"), realism="ideal"), runs["crazyflie"])
    report = (out / "REPORT.md").read_text()
    (out / "REPORT.md").unlink()
    (out / "realism.md").unlink()
    for kept_out_of_git in [*out.glob("train_*/runs/*/model_*.pt"), *out.glob("train_*/runs/*/policy.*")]:
        kept_out_of_git.unlink()  # as in a fresh clone
    only = subprocess.run([sys.executable, "scripts/realism_study.py", "--report-only", "--out", str(out)],
                          cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert only.returncode == 0, only.stdout[-2000:] + only.stderr[-2000:]
    again = (out / "REPORT.md").read_text()
    assert again.split("## Setup")[1] == report.split("## Setup")[1] and (out / "realism.md").is_file()
    assert (out / "timing.json").read_text() == timing  # nothing trained or evaluated
    (out / "evals" / "ppo-ideal-s0__wind_1.json").unlink()
    assert run_main(main, ["--report-only", "--out", str(out)]) == 2  # not a finished study
