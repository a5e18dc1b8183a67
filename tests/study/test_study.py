"""The whole study pipeline end to end at tiny sizes, and its resumability."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from newton_servo.rl.train_config import run_done
from newton_servo.study.driver import Left
from newton_servo.study.evaluations import run_evaluations
from newton_servo.study.jobs import Deadline, StudyConfig, eval_jobs
from newton_servo.study.run import run_study


def classical(cfg: StudyConfig) -> list:
    """The study's evaluations of the classical controllers."""
    return [job for job in eval_jobs(cfg) if job.method.classical]


@pytest.mark.slow
def test_reproduce_end_to_end_and_skip(tmp_path, repo_root):
    out = tmp_path / "results"
    cmd = [sys.executable, "scripts/reproduce.py", "--seeds", "2", "--budget", "768", "--num-envs", "32",
           "--episodes", "4", "--device", "cpu", "--out", str(out)]
    cfg = StudyConfig(out=str(out), seeds=2, episodes=4)
    late = run_evaluations(cfg, eval_jobs(cfg), quiet=True, deadline=Deadline(0.0))
    assert (late.done, late.left) == (0, len(eval_jobs(cfg)))  # none started late
    part = subprocess.run(cmd + ["--stop-after", "0.001"], cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert part.returncode == 75, part.stdout[-2000:] + part.stderr[-2000:]  # stopped with work left
    assert not (out / "REPORT.md").exists()
    first = sum(run_done(p) for p in (out / "runs").iterdir()) if (out / "runs").is_dir() else 0
    assert first < 14
    # two runs at once (subprocesses), the classical controllers evaluated meanwhile
    r = subprocess.run(cmd + ["--jobs", "2"], cwd=repo_root, capture_output=True, text=True, timeout=1500)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    for t in ("table1_curricula", "table2_ablation", "table3_motion", "table4_robustness", "table5_intrinsics"):
        assert (out / f"{t}.md").read_text().startswith("|"), t
        assert (out / f"{t}.csv").read_text().count("\n") >= 5, t
    assert (out / "training_curves.png").read_bytes()[:4] == b"\x89PNG"
    report = (out / "REPORT.md").read_text()
    assert "Welch" in report and "Classical 3D" in report and "## The paper's claims" in report
    section = report.split("## The paper's claims")[1].split("\n## ")[0]
    verdicts = [line.split(" | ")[1] for line in section.splitlines()[4:] if line.startswith("| ")]
    assert len(verdicts) == 11 and all(v in ("holds", "contradicted", "not shown") or v.startswith("inconclusive")
                                       for v in verdicts), verdicts
    runs = sorted(p.name for p in (out / "runs").iterdir() if p.is_dir())
    assert len(runs) == 2 * 4 + 2 * 3  # four curricula + three ablations, two seeds each
    evals = list((out / "evals").glob("*.json"))
    assert len(evals) == 14 + 2 * 7 * 2 + 2 * 2 + 2 * 8  # static for all, 7 more for direct/visual, 2 focal scales for
    # No Depth, the classical controllers under all 8
    stamp = {p: p.stat().st_mtime_ns for p in evals}
    checkpoints = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*/model_*.pt")}
    again = subprocess.run(cmd, cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert {p: p.stat().st_mtime_ns for p in evals} == stamp  # nothing re-evaluated
    assert {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*/model_*.pt")} == checkpoints  # nor trained
    timing = json.loads((out / "timing.json").read_text())
    # the second call went on from the first (its part trained the other runs); the third trained none
    assert [p["runs"] for p in timing["train_parts"]] == ([first] if first else []) + [14 - first]
    assert sum(p["evals"] for p in timing["eval_parts"]) == len(evals)
    side = [p for p in timing["eval_parts"] if p.get("what") == "classical controllers, during training"]
    assert len(side) == 1 and side[0]["evals"] == 2 * 8  # every classical evaluation ran beside the training
    assert "alongside the training" in report and "2 at once" in report
    commits = {p["commit"] for p in timing["train_parts"] + timing["eval_parts"]}
    assert len(commits) == 1  # each part says what code made it, and so does the report
    commit = commits.pop()
    assert f"Training runs made at commit {commit.split('+')[0]} (14 runs" in report  # '+dirty' said in words there
    assert f"evaluations made at commit {commit.split('+')[0]} ({len(evals)} evaluations" in report
    # --report-only rewrites the outputs from the files (settings read from the runs), training and evaluating nothing
    (out / "REPORT.md").unlink()
    (out / "table3_motion.md").unlink()
    only = subprocess.run([sys.executable, "scripts/reproduce.py", "--report-only", "--out", str(out)], cwd=repo_root,
                          capture_output=True, text=True, timeout=600)
    assert only.returncode == 0, only.stdout[-2000:] + only.stderr[-2000:]
    assert (out / "table3_motion.md").is_file() and "768 env-steps per training run (32 environments" in (
        out / "REPORT.md").read_text()
    assert {p: p.stat().st_mtime_ns for p in evals} == stamp and json.loads((out / "timing.json").read_text()) == timing
    moved = evals[-1].rename(evals[-1].with_suffix(".bak"))
    only = subprocess.run([sys.executable, "scripts/reproduce.py", "--report-only", "--out", str(out)], cwd=repo_root,
                          capture_output=True, text=True, timeout=600)
    assert only.returncode == 2 and "1 evaluations missing" in only.stderr
    moved.rename(evals[-1])
    # an evaluation made in another environment is work left: a part that stops before redoing it says so
    stale = json.loads(evals[0].read_text())
    stale["config"]["env"]["sim"]["solver"] = "xpbd"
    evals[0].write_text(json.dumps(stale))
    cut = StudyConfig(out=str(out), seeds=2, budget_env_steps=768, num_envs=32, episodes=4, stop_after_s=0.0)
    assert run_study(cut, quiet=True).left == Left(train=0, eval=1, why="time")


def test_revision_of_a_copy_without_git(tmp_path, monkeypatch):
    """A device machine runs a copy of the tree with no .git: the commit comes from NEWTON_SERVO_COMMIT."""
    from newton_servo import runio  # noqa: PLC0415

    monkeypatch.setattr(runio, "REPO_ROOT", tmp_path)
    monkeypatch.delenv("NEWTON_SERVO_COMMIT", raising=False)
    assert runio.git_revision() == {"commit": "unknown", "dirty": False}
    monkeypatch.setenv("NEWTON_SERVO_COMMIT", "0123456789abcdef")
    assert runio.short_revision() == "0123456789"


def test_a_study_written_into_results_does_not_make_the_code_dirty(tmp_path, monkeypatch):
    from newton_servo import runio  # noqa: PLC0415

    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    (tmp_path / "results").mkdir()
    (tmp_path / "code.py").write_text("x = 1\n")
    (tmp_path / "results" / "REPORT.md").write_text("old\n")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c")
    monkeypatch.setattr(runio, "REPO_ROOT", tmp_path)
    (tmp_path / "results" / "REPORT.md").write_text("new\n")
    (tmp_path / "results" / "table1.md").write_text("|\n")
    assert runio.git_revision()["dirty"] is False  # the study's own outputs
    (tmp_path / "code.py").write_text("x = 2\n")
    assert runio.git_revision()["dirty"] is True  # a change to the code


def test_a_study_refuses_runs_and_evaluations_made_with_other_settings(tmp_path):
    from newton_servo.config import apply_overrides
    from newton_servo.rl.train import train
    from newton_servo.rl.train_config import TrainConfig
    from newton_servo.runio import RunError, atomic_write_json
    from newton_servo.study.driver import check_run_settings

    run = tmp_path / "runs" / "direct-full-s0"
    train(apply_overrides(TrainConfig(), {"env.num_envs": 16, "budget_env_steps": 384, "ppo.num_steps_per_env": 8}),
          run, quiet=True)
    assert run_done(run)
    check_run_settings(StudyConfig(out=str(tmp_path), num_envs=16, budget_env_steps=384), run)  # the same: reused
    with pytest.raises(RunError, match="was trained with"):
        check_run_settings(StudyConfig(out=str(tmp_path), num_envs=16, budget_env_steps=768), run)
    with pytest.raises(RunError, match="was trained with"):  # a finished run too, before any work starts
        run_study(StudyConfig(out=str(tmp_path), seeds=1, num_envs=16, budget_env_steps=768), quiet=True)
    cfg = StudyConfig(out=str(tmp_path), seeds=2, episodes=8)
    atomic_write_json(tmp_path / "evals" / "classical2d__static.json",
                      {"config": {"eval": {"episodes": 4, "runs": 2, "seed": 2000}}, "metrics": {}})
    with pytest.raises(RunError, match="was evaluated with"):
        run_evaluations(cfg, classical(cfg), quiet=True)


def test_evaluations_made_with_other_physics_are_evaluated_again(tmp_path):
    """An evaluation from before a default changed (here the solver) is stale: the study evaluates it again, so that
    every method meets the same environment; one made with this code's settings (in any checkout) is kept."""
    from newton_servo.config import EnvConfig, to_dict
    from newton_servo.evaluation.settings import current_settings, differences, saved_settings
    from newton_servo.runio import atomic_write_json
    from newton_servo.study.evaluations import eval_done
    from newton_servo.study.jobs import eval_path

    cfg = StudyConfig(out=str(tmp_path), seeds=2, episodes=4)
    env = to_dict(EnvConfig(device="cpu"))
    elsewhere = {**env, "num_envs": 4, "obs": "full", "scene": {**env["scene"], "usd_path": "/elsewhere/servo.usda"}}
    jobs = classical(cfg)
    for job in jobs:  # made in another checkout of the same code
        atomic_write_json(eval_path(cfg, job), {"config": {"eval": {"episodes": 4, "runs": 2, "seed": 2000},
                                                           "env": elsewhere}})
    assert all(eval_done(cfg, job) for job in jobs)
    kept = run_evaluations(cfg, jobs, quiet=True, deadline=Deadline(0.0))
    assert (kept.done, kept.left) == (0, 0)  # all kept
    stale = eval_path(cfg, jobs[3])
    atomic_write_json(stale, {"config": {"eval": {"episodes": 4, "runs": 2, "seed": 2000},
                                         "env": {**env, "sim": {**env["sim"], "solver": "xpbd"}}}})
    assert not eval_done(cfg, jobs[3]) and eval_done(cfg, jobs[2])  # a stale one counts as work left
    assert differences(saved_settings(stale), current_settings("cpu")) == "sim.solver xpbd -> semi_implicit"
    part = run_evaluations(cfg, jobs, quiet=True)
    assert (part.done, part.left, part.replaced) == (1, 0, 1) and eval_done(cfg, jobs[3])  # redone, the others untouched
    redone = json.loads(stale.read_text())
    assert redone["config"]["env"]["sim"]["solver"] == "semi_implicit" and redone["git"]["commit"]
    assert len(redone["metrics"]["reward"]["runs"]) == 2


def test_a_signal_stops_the_study_and_reaches_its_training_processes():
    import os
    import signal

    from newton_servo.study.driver import stop_on_signals

    class Proc:
        got: list = []

        def send_signal(self, sig):
            self.got.append(sig)

        def kill(self):
            self.got.append("kill")

    deadline, procs = Deadline(), {Proc()}
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        with stop_on_signals(deadline, procs, (signal.SIGTERM, signal.SIGINT)):
            os.kill(os.getpid(), signal.SIGINT)  # the first: stop starting work, ask the runs to stop
            time.sleep(0.1)
            assert deadline.passed() and Proc.got == [signal.SIGTERM]
            os.kill(os.getpid(), signal.SIGTERM)  # the second: kill them
            time.sleep(0.1)
    assert Proc.got == [signal.SIGTERM, "kill"]
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before  # the caller's handlers again


def test_welch_and_the_verdict_rules():
    import numpy as np
    from scipy import stats

    from newton_servo.study.stats import exceeds, tost, verdict, welch

    a, b = np.array([1.0, 2.0, 3.0, 4.0]), np.array([2.0, 4.0, 6.0, 9.0])
    assert welch(a, b) == pytest.approx(stats.ttest_ind(a, b, equal_var=False).pvalue)
    assert welch(np.array([1.0, np.nan, 2.0, 3.0, 4.0]), b) == pytest.approx(welch(a, b))  # non-finite runs dropped
    assert np.isnan(welch(np.array([1.0]), b)) and np.isnan(welch(np.array([1.0, np.nan]), b))  # one run: no test
    assert welch(np.ones(3), np.zeros(3)) == 0.0 and welch(np.ones(3), np.ones(3)) == 1.0
    assert verdict(True, False, 0.01) == "holds" and verdict(False, True, 0.01) == "contradicted"
    assert verdict(False, False, 0.5) == "not shown" and verdict(True, False, 0.01, float("nan")).startswith("inconclusive")
    x = np.array([0.3, -0.2, 0.5, 0.1, 0.4])  # TOST: the larger of the two one-sided p-values
    p_low = stats.ttest_1samp(x, -1.0, alternative="greater").pvalue
    p_high = stats.ttest_1samp(x, 1.0, alternative="less").pvalue
    assert tost(x, 1.0) == pytest.approx(max(p_low, p_high)) and tost(x, 1.0) < 0.05
    assert tost(x + 3.0, 1.0) > 0.5 and tost(x, 0.05) > 0.05  # far outside, or a margin too tight to show
    assert np.isnan(tost(np.array([0.1]), 1.0)) and tost(np.zeros(3), 1.0) == 0.0 and tost(np.full(3, 2.0), 1.0) == 1.0
    y = x - 3.0  # beyond -1 on its side: one-sided t-test of |mean| > margin
    assert exceeds(y, 1.0) == pytest.approx(stats.ttest_1samp(y, -1.0, alternative="less").pvalue) and exceeds(y, 1.0) < 0.05
    assert exceeds(x, 1.0) > 0.5 and exceeds(np.full(3, 2.0), 1.0) == 0.0 and np.isnan(exceeds(np.array([3.0]), 1.0))


def test_tables_escape_pipes_and_write_numeric_csv():
    import csv
    import io

    import numpy as np

    from newton_servo.study.stats import Stat, pct, table

    md, text = table(["method", "|dR|", "reward"], [["A|B", pct(np.array([1.0, 3.0])), Stat.of(np.array([2.0]), 2)]])
    header, row = md.splitlines()[0], md.splitlines()[2]
    assert header.count("|") - header.count("\\|") == 4 and row.count("|") - row.count("\\|") == 4  # 3 cells each
    assert "+2.00 +- 1.41 %" in row and "2.00 (1 run)" in row  # a change's std in points; one run has none
    rows = list(csv.reader(io.StringIO(text)))
    assert rows[0] == ["method", "|dR| mean", "|dR| std", "reward mean", "reward std"]
    assert rows[1][0] == "A|B" and [float(x) for x in rows[1][1:4]] == pytest.approx([2.0, np.sqrt(2), 2.0])
    assert rows[1][4] == ""  # no std of one run
    # a run whose metric is undefined (NaN) is left out, and the cell says so
    assert str(Stat.of(np.array([1.0, np.nan, 3.0]), 1)) == "2.0 +- 1.4 (2 of 3 runs)"
    assert str(Stat.of(np.array([np.nan, np.nan]), 1)) == "n/a"
    assert str(Stat.of(np.array([np.nan, 2.0, np.nan]), 1)) == "2.0 (1 of 3 runs)"


@pytest.mark.slow
def test_sigterm_mid_study_stops_its_runs_with_checkpoints(tmp_path, repo_root):
    """SIGTERM to reproduce.py with two runs at once: both save and stop, none counts as done, exit 75."""
    import os
    import signal

    out = tmp_path / "study"
    cmd = [sys.executable, "scripts/reproduce.py", "--seeds", "1", "--budget", "98304", "--num-envs", "64",
           "--episodes", "4", "--device", "cpu", "--jobs", "2", "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=repo_root, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    runs = [out / "runs" / "direct-full-s0", out / "runs" / "visual-full-s0"]
    deadline = time.time() + 240
    while not all((r / "config.json").is_file() for r in runs) and time.time() < deadline:
        time.sleep(0.5)
    time.sleep(3)
    os.kill(proc.pid, signal.SIGTERM)
    text = proc.communicate(timeout=240)[0]
    assert proc.returncode == 75, text[-3000:]
    assert "Traceback" not in text
    for r in runs:
        assert list(r.glob("model_*.pt")) and not (r / "policy.onnx").exists() and not (r / ".lock").exists(), r
        assert not run_done(r)


def test_a_claim_holds_is_contradicted_or_is_not_shown():
    import numpy as np

    from newton_servo.study.claims import _pair

    hi, lo = np.array([10.0, 10.5, 9.5, 10.2]), np.array([5.0, 5.5, 4.5, 5.2])
    assert _pair("a above b", hi, lo, "x")[1] == "holds"
    assert _pair("a above b", lo, hi, "x")[1] == "contradicted"  # the opposite, shown
    noisy = np.array([4.0, 16.0, 2.0, 18.0])
    assert _pair("a above b", noisy, hi, "x")[1] == "not shown"  # neither way at alpha
    assert _pair("a above b", np.array([1.0]), hi, "x")[1].startswith("inconclusive")


def test_parts_table_says_how_many_runs_really_ran_at_once():
    from newton_servo.study.record import parts_table
    part = {"device": "cuda:0", "card": "H100", "wall_s": 60.0, "jobs": 8}
    table = parts_table({"train_parts": [{**part, "runs": 16, "per_run_s": [110.2, 119.7]},
                                         {**part, "runs": 3, "per_run_s": [53.6, 53.9]},
                                         {**part, "runs": 1, "per_run_s": [40.0]}]})
    rows = table.splitlines()[2:]
    assert "16 runs, 8 at once; 110-120 s per run" in rows[0]
    assert "3 runs, 3 at once; 54 s per run" in rows[1]  # the last part had fewer runs than slots
    assert "1 run; 40 s per run" in rows[2] and "at once" not in rows[2]
