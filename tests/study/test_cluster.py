"""Studies on a Ray cluster (`--ray`): the same tables as without it, a killed training task resumed from its newest
checkpoint, and the file shipping between the driver and the tasks."""

from __future__ import annotations

import json
import os
import pathlib
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

import pytest

from newton_servo.runio import RunError, list_checkpoints, read_curves
from newton_servo.study.cluster import (
    TASK_PREFIX,
    FolderWatch,
    RayConfig,
    check_code,
    pack,
    ray_module,
    task_folder,
    unpack,
)

SWEEP = ["--budgets", "768", "1536", "--seeds", "2", "--num-envs", "32", "--episodes", "4", "--device", "cpu"]


@pytest.fixture(scope="module")
def ray_cluster():
    """A local Ray cluster of two worker processes, which `--ray` (any address) uses since Ray is connected."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.mark.slow
def test_a_sweep_on_ray_writes_the_tables_of_one_without(tmp_path, repo_root, ray_cluster):
    from newton_servo.cli.budget_sweep import main  # noqa: PLC0415

    assert main(SWEEP + ["--out", str(tmp_path / "ray"), "--ray", "auto"]) == 0  # in this process: the cluster above
    plain = subprocess.run([sys.executable, "scripts/budget_sweep.py", *SWEEP, "--out", str(tmp_path / "plain")],
                           cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert plain.returncode == 0, plain.stderr[-2000:]
    on, off = tmp_path / "ray", tmp_path / "plain"
    assert (on / "budget_sweep.csv").read_text() == (off / "budget_sweep.csv").read_text()

    def table(folder):  # the results table (the rest names the time and the machines)
        text = (folder / "budget_sweep.md").read_text()
        return text.split("\n## ")[0].split("\n", 3)[3]

    assert table(on) == table(off)
    for ev in sorted(off.glob("budget_*/evals/*.json")):  # each evaluation the same, but for its wall-clock
        a, b = json.loads(ev.read_text()), json.loads((on / ev.relative_to(off)).read_text())
        a.pop("wall_s"), b.pop("wall_s")
        assert a == b, ev.name
    def names(run):  # TensorBoard names its file by time, host and process
        return {"events" if p.name.startswith("events.out") else p.name for p in run.iterdir() if p.is_file()}

    for run in sorted(off.glob("budget_*/runs/*/")):  # the runs' folders in today's layout, the same files
        assert names(run) == names(on / run.relative_to(off))
        assert read_curves(run)[-1]["iteration"] == read_curves(on / run.relative_to(off))[-1]["iteration"]
    timing = json.loads((on / "timing.json").read_text())
    assert all(p.get("ray") and p["machine"].startswith("Ray cluster of 1 node") for p in timing["train_parts"])
    attempts = json.loads(next(on.glob("budget_768/runs/direct-full-s0.ray.json")).read_text())["attempts"]
    assert [a["outcome"] for a in attempts] == ["trained"]
    from newton_servo.rl.train import command_line  # noqa: PLC0415

    made = json.loads((on / "budget_768" / "runs" / "direct-full-s0" / "config.json").read_text())
    assert made["command"] == command_line()  # the driver's command, not the Ray worker's


def test_a_killed_training_task_resumes_from_its_newest_checkpoint(tmp_path, ray_cluster):
    from newton_servo.rl.train_config import run_done  # noqa: PLC0415
    from newton_servo.study.driver import Part, drive  # noqa: PLC0415
    from newton_servo.study.jobs import DIRECT, StudyConfig, run_dir  # noqa: PLC0415

    cfg = StudyConfig(out=str(tmp_path), seeds=1, num_envs=32, budget_env_steps=32 * 24 * 60, episodes=4,
                      overrides=(("save_interval", 2),), ray=RayConfig(address="auto", retries=1))
    run = DIRECT.run(0)
    path = run_dir(cfg, run)
    record = path.parent / f"{path.name}.ray.json"
    result = {}
    driver = threading.Thread(target=lambda: result.update(left=drive([Part(cfg, [run], [])], quiet=True)))
    driver.start()
    t0 = time.time()
    while not (list_checkpoints(path) and record.is_file() and "pid" in json.loads(record.read_text())["attempts"][0]):
        assert driver.is_alive() and time.time() - t0 < 300, "no checkpoint reached the driver"
        time.sleep(0.05)
    first = json.loads(record.read_text())["attempts"][0]
    held = list_checkpoints(path)[0][0]
    os.kill(first["pid"], signal.SIGKILL)  # the task's process dies, as with a node lost
    driver.join(timeout=600)
    assert not result["left"].any and run_done(path)
    attempts = json.loads(record.read_text())["attempts"]
    assert len(attempts) == 2 and attempts[0]["outcome"] != "trained" and attempts[1]["outcome"] == "trained"
    assert attempts[0]["from_iteration"] == 0 and attempts[1]["from_iteration"] >= held > 0  # not from the start
    assert attempts[1]["pid"] != first["pid"]
    rows = [r["iteration"] for r in read_curves(path)]
    assert rows == list(range(1, 61)) and list_checkpoints(path)[0][0] == 60  # every iteration once, to the end


def test_a_task_gives_up_when_retries_are_spent(tmp_path, ray_cluster):
    from newton_servo.study.driver import Part, drive  # noqa: PLC0415
    from newton_servo.study.jobs import DIRECT, StudyConfig, run_dir  # noqa: PLC0415

    cfg = StudyConfig(out=str(tmp_path), seeds=1, num_envs=32, budget_env_steps=32 * 24 * 400, episodes=4,
                      overrides=(("save_interval", 2),), ray=RayConfig(address="auto", retries=0))
    run = DIRECT.run(0)
    record = run_dir(cfg, run).parent / f"{run_dir(cfg, run).name}.ray.json"
    failed = {}

    def go():
        try:
            drive([Part(cfg, [run], [])], quiet=True)
        except RuntimeError as exc:
            failed["error"] = str(exc)

    driver = threading.Thread(target=go)
    driver.start()
    t0 = time.time()
    while not (record.is_file() and "pid" in json.loads(record.read_text())["attempts"][0]):
        assert driver.is_alive() and time.time() - t0 < 300
        time.sleep(0.05)
    os.kill(json.loads(record.read_text())["attempts"][0]["pid"], signal.SIGKILL)
    driver.join(timeout=600)
    assert "attempt 1 of 1" in failed["error"]
    assert len(json.loads(record.read_text())["attempts"]) == 1


def test_files_go_checkpoints_after_curves_and_the_policy_last(tmp_path, monkeypatch):
    src = tmp_path / "src" / "run"
    src.mkdir(parents=True)
    for name in ("model_4.pt", "curves.csv", "config.json", "policy.onnx", "scene.usda", ".lock", ".x.tmp"):
        (src / name).write_text(name)
    files = pack(tmp_path / "src", [src, tmp_path / "src" / "missing.json"])
    assert sorted(files) == ["run/config.json", "run/curves.csv", "run/model_4.pt", "run/policy.onnx", "run/scene.usda"]
    order = []
    import newton_servo.study.cluster as cluster  # noqa: PLC0415

    real = cluster.atomic_write_bytes
    monkeypatch.setattr(cluster, "atomic_write_bytes", lambda path, data: (order.append(path.name), real(path, data)))
    unpack(tmp_path / "dst", files, removed=["run/gone.pt"])
    assert order == ["config.json", "curves.csv", "scene.usda", "model_4.pt", "policy.onnx"]
    assert (tmp_path / "dst" / "run" / "model_4.pt").read_text() == "model_4.pt"
    with pytest.raises(RunError, match="outside its folder"):
        unpack(tmp_path / "dst", {"../escape.json": b"{}"})


def test_folder_watch_sends_what_changed_and_what_went(tmp_path):
    watch = FolderWatch(tmp_path)
    (tmp_path / "a.pt").write_bytes(b"1")
    (tmp_path / "curves.csv").write_text("x")
    assert watch.changes() == ({"a.pt": b"1", "curves.csv": b"x"}, [])
    assert watch.changes() == ({}, [])
    (tmp_path / "curves.csv").write_text("xy")
    (tmp_path / "a.pt").unlink()
    assert watch.changes() == ({"curves.csv": b"xy"}, ["a.pt"])


def test_a_node_of_another_commit_and_bad_settings_are_refused(monkeypatch):
    import newton_servo.study.cluster as cluster  # noqa: PLC0415

    monkeypatch.setattr(cluster, "git_revision", lambda: {"commit": "a" * 40, "dirty": False})
    check_code({"commit": "a" * 40})
    check_code({"commit": "unknown"})  # a copy that does not know its commit is not refused
    with pytest.raises(RunError, match="install the same commit"):
        check_code({"commit": "b" * 40})
    for bad in ({"gpus_per_task": 0.0}, {"gpus_per_task": 2.0}, {"cpus_per_task": 0.0}, {"retries": -1}):
        with pytest.raises(RunError):
            RayConfig(**bad)
    monkeypatch.setitem(sys.modules, "ray", None)  # not installed
    with pytest.raises(RunError, match=r"\.\[cluster\]"):
        ray_module()


@pytest.mark.parametrize("cli", ["reproduce", "budget_sweep", "realism_study", "reacquisition_study"])
@pytest.mark.parametrize("bad", [["--ray-retries", "-1"], ["--ray-gpus-per-task", "1.5"]])
def test_the_studies_refuse_bad_ray_settings_in_one_line(cli, bad, tmp_path, capsys):
    import importlib  # noqa: PLC0415

    from newton_servo.cli import run_main  # noqa: PLC0415

    main = importlib.import_module(f"newton_servo.cli.{cli}").main
    code = run_main(main, ["--device", "cpu", "--out", str(tmp_path / "out"), "--ray", "local", *bad])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "--ray-" in err, err
    assert not (tmp_path / "out").exists()


def test_a_task_folder_clears_those_of_processes_that_are_gone(tmp_path, monkeypatch):
    """A worker killed with SIGKILL leaves its task folder: the next task on the node removes it, and leaves a live
    process's folder, another host's and anything else alone."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    gone = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                              text=True, check=True).stdout)
    host = socket.gethostname()
    stale = tmp_path / f"{TASK_PREFIX}{host}.{gone}-abc"
    stale.mkdir()
    (stale / "model_50.pt").write_bytes(b"x")
    live = tmp_path / f"{TASK_PREFIX}{host}.{os.getpid()}-def"
    other_host = tmp_path / f"{TASK_PREFIX}elsewhere.{gone}-ghi"  # another host's process: not this host's to judge
    other = tmp_path / "someone-else"
    for d in (live, other_host, other):
        d.mkdir()
    with task_folder() as tmp:
        folder = pathlib.Path(tmp)
        assert folder.parent == tmp_path and folder.name.startswith(f"{TASK_PREFIX}{host}.{os.getpid()}-")
        assert not stale.exists() and live.exists() and other_host.exists() and other.exists()
    assert not folder.exists()
