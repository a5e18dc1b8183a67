"""The recipe search: its rule, its interval, its refusals, and the whole search and validation at tiny sizes."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from newton_servo.runio import RunError
from newton_servo.study.jobs import RecipeConfig
from newton_servo.study.recipe import choose, clopper_pearson


def test_clopper_pearson_against_known_intervals():
    assert clopper_pearson(9, 10) == pytest.approx((0.5550, 0.9975), abs=1e-4)
    assert clopper_pearson(5, 5) == pytest.approx((0.4782, 1.0), abs=1e-4)
    assert clopper_pearson(0, 5) == pytest.approx((0.0, 0.5218), abs=1e-4)


def test_the_rule_takes_the_largest_share_of_seeds_then_the_reward():
    seed = lambda meets, reward: {"meets": meets, "reward": reward}  # noqa: E731
    scores = {"a": [seed(True, 80), seed(False, 99)], "b": [seed(True, 85), seed(True, 85)],
              "c": [seed(True, 90), seed(True, 91)]}
    assert choose(scores) == "c"  # two of two, and the higher reward of the two that share it
    assert choose({"a": scores["a"], "b": scores["b"]}) == "b"


@pytest.mark.parametrize("changes, needle", [({"search_seeds": (0, 1), "heldout_seeds": (1, 2)}, "are also search"),
                                             ({"recipe": "secret_sauce"}, "unknown recipe"),
                                             ({"heldout_seeds": ()}, "held-out seeds")])
def test_a_search_with_bad_settings_is_refused(changes, needle):
    with pytest.raises(RunError, match=needle):
        RecipeConfig(**changes)


@pytest.mark.slow
def test_recipe_search_end_to_end_and_skip(tmp_path, repo_root):
    out = tmp_path / "recipe"
    cmd = [sys.executable, "scripts/recipe_search.py", "--candidates", "baseline", "random_start", "--search-seeds",
           "0", "1", "--heldout-seeds", "5", "6", "--budget", "768", "--num-envs", "32", "--episodes", "4", "--runs",
           "1", "--device", "cpu", "--out", str(out)]
    part = subprocess.run(cmd + ["--stop-after", "0.001"], cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert part.returncode == 75 and not (out / "recipe.md").exists(), part.stdout[-2000:] + part.stderr[-2000:]
    r = subprocess.run(cmd, cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    record = json.loads((out / "recipe.json").read_text())
    assert set(record["search"]) == {"baseline", "random_start"} and record["recipe"] in record["search"]
    assert set(record["heldout"]) == {record["recipe"], "baseline"}  # validated beside the baseline
    assert {s["seed"] for v in record["heldout"].values() for s in v} == {5, 6}
    runs = out / "search" / "random_start" / "runs"
    assert json.loads((runs / "visual-full-s0" / "config.json").read_text())["train"]["init_at_random_ep_len"] is True
    assert json.loads((out / "search" / "baseline" / "runs" / "visual-full-s0" / "config.json").read_text())[
        "train"]["init_at_random_ep_len"] is False
    evaluation = json.loads((out / "heldout" / "baseline" / "evals" / "visual-full-s5__static.json").read_text())
    assert evaluation["config"]["eval"]["episodes"] == 4
    lines = (out / "heldout.csv").read_text().splitlines()
    assert len(lines) == 1 + 2 * len(record["heldout"]) and (out / "recipe.md").read_text().count("held-out") > 2
    checkpoints = {p: p.stat().st_mtime_ns for p in out.glob("*/*/runs/*/model_*.pt")}
    again = subprocess.run(cmd, cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and {p: p.stat().st_mtime_ns for p in out.glob("*/*/runs/*/model_*.pt")} == checkpoints
