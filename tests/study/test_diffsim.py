"""The differentiable-simulation comparison (issue 29): a tiny APG and PPO study end to end, resumed, and the summary's
counting of seeds at the paper's level against hand-made rows."""

from __future__ import annotations

import csv
import json

from newton_servo.study.diffsim import DiffsimConfig, run_dir_of, run_study
from newton_servo.study.diffsim_report import summarise_method


def test_a_tiny_study_writes_its_outputs_and_resumes(tmp_path):
    cfg = DiffsimConfig(out=tmp_path, methods=("apg", "ppo"), seeds=(0,), diff_num_envs=8, diff_iterations=4,
                        ppo_budget=20_000, checkpoints=2, episodes=4)
    summary = run_study(cfg, log=lambda line: None)
    rows = list(csv.DictReader((tmp_path / "curves_ideal.csv").open()))
    assert [(r["method"], int(r["iteration"])) for r in rows] == [("apg", 2), ("apg", 4), ("ppo", 1)]
    apg = [r for r in rows if r["method"] == "apg"]
    assert int(apg[1]["env_steps"]) == 2 * int(apg[0]["env_steps"]) == 4 * 8 * 64
    assert 0 < float(apg[0]["wall_s"]) < float(apg[1]["wall_s"])
    assert all(0.0 <= float(r["model_survival"]) <= 1.0 and r["model_reward"] for r in apg)  # the model's side
    assert not [r for r in rows if r["method"] == "ppo"][0]["model_reward"]
    assert summary["methods"]["apg"]["seeds"] == 1 and summary["methods"]["apg"]["final_at_level"] == 0
    assert json.loads((tmp_path / "summary_ideal.json").read_text())["methods"].keys() == {"apg", "ppo"}
    assert (tmp_path / "curves_ideal.png").stat().st_size > 0
    assert "| APG | 1 |" in (tmp_path / "REPORT.md").read_text()
    # again: nothing is trained or evaluated anew; an unfinished run is trained again from its start
    policy = run_dir_of(cfg, "apg", 0) / "policy.onnx"
    stamp = policy.stat().st_mtime_ns
    ppo_dir = run_dir_of(cfg, "ppo", 0)
    (ppo_dir / "policy.onnx").unlink()
    (ppo_dir / "stale.txt").write_text("left by a crash")
    run_study(cfg, log=lambda line: None)
    assert policy.stat().st_mtime_ns == stamp
    assert (ppo_dir / "policy.onnx").is_file() and not (ppo_dir / "stale.txt").exists()


def test_the_summary_counts_seeds_at_the_paper_level():
    def row(seed, it, success, survival):
        return {"seed": seed, "iteration": it, "env_steps": it * 1000, "wall_s": float(it), "reward": 50.0,
                "success": success, "survival": survival, "depth_error": 0.5}

    rows = [row(0, 1, 0.5, 0.99), row(0, 2, 0.2, 0.99),  # at the level early, not at the end
            row(1, 1, 0.1, 1.0), row(1, 2, 0.4, 0.97),  # at the level at the end only
            row(2, 1, 0.9, 0.96), row(2, 2, 0.9, 0.5)]  # never (survival)
    s = summarise_method(rows, (0, 1, 2))
    assert (s["seeds"], s["final_at_level"], s["ever_at_level"]) == (3, 1, 2)
    assert s["first_level_wall_s"] == [1.0, 2.0] and s["first_level_env_steps"] == [1000, 2000]
    assert abs(s["final"]["success"]["mean"] - 0.5) < 1e-12
