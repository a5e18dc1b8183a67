"""The benchmark entry point at tiny sizes: every mode runs and the JSON says how it was measured."""

from __future__ import annotations

import json
import subprocess
import sys


def test_bench_runs_every_mode_and_records_its_settings(tmp_path, repo_root):
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "scripts/bench.py", "--device", "cpu", "--counts", "8", "--seconds", "0.05",
                        "--json", str(out)], cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    data = json.loads(out.read_text())
    assert data["device"] == "cpu" and data["seconds_per_point"] == 0.05 and data["solver"] == "semi_implicit"
    rows = {(row["mode"], row["num_envs"]) for row in data["rows"]}
    assert rows == {("physics", 8), ("rasterised", 8), ("raytraced", 8), ("rasterised+policy", 8)}
    assert all(row["env_steps_per_s"] > 0 and row["step_ms"] > 0 for row in data["rows"])
    assert "| rasterised | ideal | merged | 8 |" in r.stdout and "peak:" in r.stdout  # the table a person reads


def test_bench_measures_realism_presets_side_by_side(tmp_path, repo_root):
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "scripts/bench.py", "--device", "cpu", "--counts", "8", "--seconds", "0.05",
                        "--modes", "rasterised", "--realism", "ideal", "crazyflie", "--json", str(out)], cwd=repo_root,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    rows = json.loads(out.read_text())["rows"]
    assert [(row["mode"], row["realism"]) for row in rows] == [("rasterised", "ideal"), ("rasterised", "crazyflie")]
    assert "| rasterised | crazyflie | merged | 8 |" in r.stdout  # with its share of ideal's env-steps/s


def test_bench_measures_blob_rules_side_by_side(tmp_path, repo_root):
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "scripts/bench.py", "--device", "cpu", "--counts", "8", "--seconds", "0.05",
                        "--modes", "physics", "rasterised", "--blob", "merged", "nearest", "--json", str(out)],
                       cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    rows = [(row["mode"], row["blob"]) for row in json.loads(out.read_text())["rows"]]
    assert rows == [("physics", "merged"), ("rasterised", "merged"), ("rasterised", "nearest")]  # physics has no cue
    line = next(x for x in r.stdout.splitlines() if x.startswith("| rasterised | ideal | nearest | 8 |"))
    assert line.rstrip().endswith("% |")  # its share of merged's env-steps/s
