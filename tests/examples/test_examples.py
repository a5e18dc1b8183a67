"""The worked examples (examples/): each trains at a tiny size on the vector environment and is evaluated with the
protocol afterwards; and `bench.py --sb3` puts the one-environment wrapper and the vector adapter side by side."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

EXAMPLES = {"sb3_ppo.py": "stable_baselines3", "skrl_ppo.py": "skrl", "cleanrl_ppo.py": None}


@pytest.mark.parametrize("script", sorted(EXAMPLES))
def test_an_example_trains_and_is_evaluated_with_the_protocol(script, tmp_path, repo_root):
    if EXAMPLES[script]:
        pytest.importorskip(EXAMPLES[script])
    out = tmp_path / "result.json"
    r = subprocess.run([sys.executable, f"examples/{script}", "--num-envs", "16", "--steps", "800", "--episodes", "4",
                        "--json", str(out)], cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    res = json.loads(out.read_text())
    assert res["num_envs"] == 16 and res["steps"] >= 800 and res["env_steps_per_s"] > 0
    assert all(math.isfinite(res["metrics"][k]) for k in ("reward", "success", "survival"))
    assert 0.0 <= res["metrics"]["success"] <= 1.0 and 0.0 <= res["metrics"]["survival"] <= 1.0


def test_bench_sb3_rows_side_by_side(tmp_path, repo_root):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "sb3.json"
    r = subprocess.run([sys.executable, "scripts/bench.py", "--sb3", "--counts", "32", "--iterations", "2", "--json",
                        str(out)], cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    rows = json.loads(out.read_text())["rows"]
    assert [row["num_envs"] for row in rows] == [1, 32] and all(row["env_steps_per_s"] > 0 for row in rows)
    assert rows[0]["env_steps"] == 2048 and rows[1]["env_steps"] == 32 * 24  # whole updates: SB3's, the example's
