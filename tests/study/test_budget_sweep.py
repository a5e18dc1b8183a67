"""Direct PPO's budget sweep: the convergence rule on known numbers, and the pipeline end to end at tiny sizes."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from newton_servo.cli import run_main
from newton_servo.cli.budget_sweep import budget, main
from newton_servo.runio import RunError
from newton_servo.study.jobs import SweepConfig
from newton_servo.study.stats import welch_less
from newton_servo.study.sweep import CONVERGED_GAP_PCT, converged_budget


def test_the_smallest_converged_budget_follows_the_rule():
    r = lambda *x: np.array(x, dtype=float)  # noqa: E731
    rising = {1: r(50, 52, 51), 2: r(80, 82, 81), 4: r(90, 91, 89), 8: r(90.5, 89.5, 90.2)}
    smallest, per = converged_budget(rising)
    assert smallest == 4 and per[2][2] is False and per[4][2] and per[8][2]
    assert per[8][0] == 0.0 and per[8][1] == 1.0  # the best budget: no gap, nothing to test
    # still rising at the top: only the largest passes (the caller says convergence is not shown)
    assert converged_budget({1: r(50, 51, 49), 2: r(70, 71, 69), 4: r(90, 91, 89)})[0] == 4
    # a dip at the largest budget (beyond the gap bound): no budget is converged
    assert converged_budget({1: r(90, 91, 89), 2: r(80, 81, 79)})[0] is None
    # within the gap bound but a smaller budget in between fails: the run of passing budgets stops there
    mixed = {1: r(90, 90.5, 89.5), 2: r(70, 71, 69), 4: r(90.2, 90.0, 89.8)}
    assert converged_budget(mixed)[0] == 4
    # a budget within the bound but shown lower (tight seeds) fails on the test, not on the gap
    tight = {1: r(89.0, 89.01, 88.99), 2: r(90.0, 90.01, 89.99)}
    gap, p, ok = converged_budget(tight)[1][1]
    assert gap < CONVERGED_GAP_PCT and p < 0.05 and not ok


def test_welch_less_is_one_sided():
    a, b = np.array([1.0, 1.1, 0.9, 1.05]), np.array([2.0, 2.1, 1.9, 2.05])
    assert welch_less(a, b) < 1e-4 and welch_less(b, a) > 0.999
    assert np.isnan(welch_less([1.0], b))


@pytest.mark.parametrize("text, value", [("5M", 5_000_000), ("2.5e6", 2_500_000), ("768", 768), ("1,536", 1536),
                                         ("40k", 40_000)])
def test_budget_parsing(text, value):
    assert budget(text) == value


@pytest.mark.parametrize("argv, needle", [
    (["--budgets", "lots"], "expected a budget"),
    (["--budgets", "0M"], "positive whole number"),
    (["--budgets", "0.5"], "positive whole number"),
    (["--budgets", "100", "--num-envs", "32", "--device", "cpu"], "less than one PPO iteration"),
    (["--budgets", "1M", "1M", "--device", "cpu"], "distinct budgets"),
    (["--budgets", "1M", "--seeds", "1", "--device", "cpu"], "at least 2 seeds"),
])
def test_bad_input_is_refused_and_nothing_is_written(argv, needle, tmp_path, capsys):
    out = tmp_path / "sweep"
    try:
        code = run_main(main, argv + ["--out", str(out)])
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    assert code == 2 and needle in capsys.readouterr().err and not out.exists()


@pytest.mark.slow
def test_sweep_end_to_end_skips_what_is_done_and_stops_in_parts(tmp_path, repo_root):
    out = tmp_path / "sweep"
    cmd = [sys.executable, "scripts/budget_sweep.py", "--budgets", "768", "1536", "--seeds", "2", "--num-envs", "32",
           "--episodes", "4", "--device", "cpu", "--out", str(out)]
    part = subprocess.run(cmd + ["--stop-after", "0.001"], cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert part.returncode == 75, part.stdout[-2000:] + part.stderr[-2000:]
    assert not (out / "budget_sweep.md").exists()
    done = subprocess.run(cmd, cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    for name in ("budget_sweep.md", "budget_sweep.csv", "budget_sweep.png"):
        assert (out / name).stat().st_size > 0
    for b in (768, 1536):
        for s in range(2):
            assert (out / f"budget_{b}" / "runs" / f"direct-full-s{s}" / "policy.onnx").is_file()
            res = json.loads((out / f"budget_{b}" / "evals" / f"direct-full-s{s}__static.json").read_text())
            assert res["config"]["eval"]["episodes"] == 4
    report = (out / "budget_sweep.md").read_text()
    assert "| 768 | 1 |" in report and "| 1,536 | 2 |" in report and "Smallest converged budget" in report
    csv_lines = (out / "budget_sweep.csv").read_text().splitlines()
    assert len(csv_lines) == 3 and csv_lines[0].startswith("budget [env-steps],iterations,reward mean,reward std")
    timing = json.loads((out / "timing.json").read_text())
    trained = sum(p["runs"] for p in timing["train_parts"])
    assert trained == 4 and {p["budget"] for p in timing["train_parts"]} == {768, 1536}
    checkpoints = {p: p.stat().st_mtime_ns for p in out.glob("budget_*/runs/*/model_*.pt")}
    again = subprocess.run(cmd, cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert {p: p.stat().st_mtime_ns for p in out.glob("budget_*/runs/*/model_*.pt")} == checkpoints  # nothing trained
    assert json.loads((out / "timing.json").read_text()) == timing  # nor evaluated again
    (out / "budget_sweep.md").unlink()
    only = subprocess.run([sys.executable, "scripts/budget_sweep.py", "--report-only", "--out", str(out)], cwd=repo_root,
                          capture_output=True, text=True, timeout=600)
    assert only.returncode == 0 and (out / "budget_sweep.md").read_text().count("\n| 768 | 1 |") == 1, only.stderr
    assert json.loads((out / "timing.json").read_text()) == timing  # nothing trained or evaluated
    (out / "budget_768" / "evals" / "direct-full-s1__static.json").unlink()
    only = subprocess.run([sys.executable, "scripts/budget_sweep.py", "--report-only", "--out", str(out)], cwd=repo_root,
                          capture_output=True, text=True, timeout=600)
    assert only.returncode == 2 and "no evaluation for budget 768 seed 1" in only.stderr
    with pytest.raises(RunError, match="trained with"):  # a different number of environments is refused
        from newton_servo.study.sweep import run_sweep

        run_sweep(SweepConfig(out=str(out), budgets=(768, 1536), seeds=2, num_envs=16, episodes=4), quiet=True)


def test_a_recipe_file_is_checked_before_any_work(tmp_path, capsys):
    """--config gives every run a recipe (TrainConfig fields); an unknown field is refused with one line."""
    from newton_servo.cli import run_overrides

    good = tmp_path / "recipe.json"
    good.write_text('{"init_at_random_ep_len": true, "ppo": {"entropy_coef": 0.005}}')
    assert run_overrides(str(good)) == (("init_at_random_ep_len", True), ("ppo.entropy_coef", 0.005))
    bad = tmp_path / "bad.json"
    bad.write_text('{"ppo": {"entropy": 0.005}}')
    out = tmp_path / "sweep"
    code = run_main(main, ["--budgets", "1M", "2M", "--device", "cpu", "--config", str(bad), "--out", str(out)])
    assert code == 2 and "unknown config field 'ppo.entropy'" in capsys.readouterr().err and not out.exists()
