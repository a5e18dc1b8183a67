"""The benchmark entry point at tiny sizes: every mode runs and the JSON says how it was measured."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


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
                        "--modes", "physics", "rasterised", "--blob", "merged", "nearest", "--blob-threads", "2", "3",
                        "--json", str(out)], cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    rows = [(row["mode"], row["blob"], row["blob_threads"]) for row in json.loads(out.read_text())["rows"]]
    assert rows == [("physics", "merged", None), ("rasterised", "merged", None), ("rasterised", "nearest", 2),
                    ("rasterised", "nearest", 3)]  # physics has no cue; a nearest row per bands value
    line = next(x for x in r.stdout.splitlines() if x.startswith("| rasterised | ideal | nearest/3 | 8 |"))
    assert line.rstrip().endswith("% |")  # its share of merged's env-steps/s


def test_side_by_side_points_share_the_machines_drift(monkeypatch):
    """Two points stepped in turn on a machine that halves its speed part-way: their ratio stays the code's (2:1),
    where one after the other it would not. A fake clock, advanced by the fake steps, keeps the test exact."""
    from newton_servo.tools import bench

    clock = {"t": 0.0}
    calls = []

    def point(mode, num_envs, device, solver, realism, blob, cpu_graph, blob_threads=None):
        cost = {"merged": 1e-3, "nearest": 2e-3}[blob]

        def fn():
            calls.append(blob)
            clock["t"] += cost * (1.0 if clock["t"] < 1.0 else 2.0)  # the machine slows down after 1 s

        return fn, {"mode": mode, "num_envs": num_envs, "blob": blob, "graph": True}

    monkeypatch.setattr(bench, "_point", point)
    monkeypatch.setattr(bench.time, "perf_counter", lambda: clock["t"])
    rows = bench.bench_side_by_side([{"mode": "rasterised", "num_envs": 8, "blob": b} for b in ("merged", "nearest")],
                                    "cpu", min_s=1.0, chunk_s=0.05)
    merged, nearest = rows
    assert [r["blob"] for r in rows] == ["merged", "nearest"]
    assert nearest["env_steps_per_s"] / merged["env_steps_per_s"] == pytest.approx(0.5, rel=0.1)
    switches = sum(a != b for a, b in zip(calls, calls[1:]))
    assert switches > 10  # stepped in turn, not one after the other
    assert merged["step_ms"] > 1.0  # it ran on both sides of the slowdown
    assert clock["t"] < 2.0 * 1.0 + 1.0  # each point ran its min_s (and about no more)


def test_bench_train_measures_whole_iterations_beside_the_environment(tmp_path, repo_root):
    """`--train`: the main job's recipe trains a few iterations; its row holds the environment's own env-steps/s, the
    rollout's with the actor, and whole iterations' (collection + update), consistent with one another."""
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "scripts/bench.py", "--train", "--device", "cpu", "--counts", "16",
                        "--iterations", "2", "--seconds", "0.05", "--json", str(out)], cwd=repo_root,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    (row,) = json.loads(out.read_text())["rows"]
    assert row["num_envs"] == 16 and row["samples_per_iteration"] == 16 * 24 and row["iterations"] == 2
    assert row["collect_ms"] > 0 and row["update_ms"] > 0
    assert row["iteration_ms"] >= max(row["collect_ms"], row["update_ms"])
    assert row["train_env_steps_per_s"] < row["rollout_env_steps_per_s"]  # the update costs time
    assert row["env_env_steps_per_s"] > 0 and row["policy_env_steps_per_s"] > 0
    assert row["graph"]  # the CPU step graph, on by default
    assert any(x.startswith("| 16 | graph | eager |") for x in r.stdout.splitlines())  # the table a person reads


def test_bench_measures_the_cpu_step_graph_against_the_kernels_one_by_one(tmp_path, repo_root):
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "scripts/bench.py", "--device", "cpu", "--counts", "8", "--seconds", "0.05",
                        "--modes", "rasterised", "--cpu-graph", "both", "--json", str(out)], cwd=repo_root,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert [row["graph"] for row in json.loads(out.read_text())["rows"]] == [False, True]
    assert "| rasterised | ideal | merged | 8 | no |" in r.stdout and "| rasterised | ideal | merged | 8 | yes |" in r.stdout


def test_profile_update_times_one_update_and_lists_its_operators():
    from newton_servo.tools.train_bench import profile_update  # noqa: PLC0415

    text = profile_update("cpu", 16, rows=10)
    head, table = text.split("\n", 1)
    assert "mini-batches of 96" in head and float(head.rsplit(": ", 1)[1].split(" ms")[0]) > 0  # 24 x 16 / 4
    assert "aten::" in table and "Self CPU" in table  # an operator table of the update's work


def test_kernel_times_sum_each_kernel_per_step_without_its_module_hash():
    import warp as wp

    from newton_servo.tools.kernel_times import aggregate, kernel_name

    class R:  # a Warp TimingResult's fields
        def __init__(self, name, elapsed, filter=wp.TIMING_KERNEL):
            self.name, self.elapsed, self.filter = name, elapsed, filter

    assert kernel_name("forward kernel rasterize_rows_1a2b3c4d") == "rasterize_rows"
    assert kernel_name("memset device") == "memset device"
    results = [R("forward kernel a_0123abcd", 1.0), R("forward kernel b_89abcdef", 0.5),
               R("forward kernel a_0123abcd", 3.0), R("memset device", 0.5, wp.TIMING_MEMSET)]
    rows = aggregate(results, steps=2)
    assert [r["kernel"] for r in rows] == ["a", "b", "memset device"]  # the largest first
    assert rows[0]["launches_per_step"] == 1 and rows[0]["ms_per_step"] == 2.0
    assert abs(sum(r["share"] for r in rows) - 1.0) < 1e-12 and abs(rows[0]["share"] - 4.0 / 5.0) < 1e-12


def test_kernel_times_on_a_cpu_time_each_launch(tmp_path, repo_root):
    out = tmp_path / "kernels.json"
    r = subprocess.run([sys.executable, "scripts/bench.py", "--device", "cpu", "--kernels", "--counts", "8",
                        "--blob", "merged", "nearest", "--json", str(out)], cwd=repo_root, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    results = json.loads(out.read_text())["results"]
    assert [(x["num_envs"], x["blob"]) for x in results] == [(8, "merged"), (8, "nearest")]
    for x in results:
        names = {k["kernel"]: k for k in x["kernels"]}
        drawn_by = "rasterize" if x["blob"] == "merged" else "select_target_blob"  # (the CPU blob kernel draws)
        assert any(drawn_by in k for k in names) and "project_primitives" in names
        assert names["project_primitives"]["launches_per_step"] >= 1 and x["eager_sum_ms"] > 0
        assert x["graphed_step_ms"] > 0  # the CPU step graph beside it
    assert "| project_primitives |" in r.stdout


def test_kernel_times_on_a_gpu_name_the_rasteriser():
    import pytest
    import warp as wp

    if not wp.is_cuda_available():
        pytest.skip("CUDA only")
    from newton_servo.tools.kernel_times import time_kernels

    res = time_kernels(64, "cuda:0", steps=3)
    names = {r["kernel"] for r in res["kernels"]}
    assert any("rasterize" in k for k in names) and any("project_primitives" in k for k in names)
    assert res["eager_sum_ms"] > 0 and res["graphed_step_ms"] > 0


def test_bench_diff_times_training_windows_with_and_without_the_graphs(tmp_path, repo_root):
    """`--diff`: SHAC trains a few windows per setting (the config file's overrides, its time limit and window count
    left out); each row's window time is its forward pass plus the rest, and its env-steps/s the window's samples
    over that time."""
    config, out = tmp_path / "shac.json", tmp_path / "bench.json"
    config.write_text(json.dumps({"iterations": 50,
                                  "apg": {"horizon": 4, "time_limit_s": 0.5, "critic_lambda": 0.95}}))
    r = subprocess.run([sys.executable, "scripts/bench.py", "--diff", "--device", "cpu", "--counts", "8",
                        "--iterations", "2", "--config", str(config), "--json", str(out)], cwd=repo_root,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    rows = json.loads(out.read_text())["rows"]
    assert [(row["num_envs"], row["window_graph"], row["horizon"]) for row in rows] == [(8, False, 4), (8, True, 4)]
    for row in rows:
        assert row["iterations"] == 2 and row["algorithm"] == "shac"
        assert row["window_ms"] >= row["forward_ms"] > 0 and row["rest_ms"] > 0
        assert row["train_env_steps_per_s"] == pytest.approx(4 * 8 / (row["window_ms"] / 1e3))
    assert any(x.startswith("| shac | 8 | graphs |") for x in r.stdout.splitlines())  # the table a person reads
