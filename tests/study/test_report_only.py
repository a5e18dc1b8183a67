"""A fresh clone re-renders a study's and a sweep's outputs with `--report-only` from what git keeps of them (each
run's config.json and curves.csv, the evaluations, timing.json; .gitignore drops the checkpoints, policies, events and
logs), identical to the outputs made beside the checkpoints: REPORT.md but for its generation line, the tables and the
figure byte for byte.

The studies are made up here (training 14 runs and making 62 evaluations would take minutes): run folders as training
writes them, with the fixture run's curve columns, and the committed CPU study's and budget sweep's evaluations with
this study's evaluation runs and seed."""

from __future__ import annotations

import json
import pathlib
import shutil
import subprocess

import numpy as np
import pytest

from newton_servo.config import to_dict
from newton_servo.rl.train import budget_record
from newton_servo.rl.train_config import make_train_config
from newton_servo.runio import atomic_write_json, git_revision, read_curves, write_curves
from newton_servo.study.jobs import (
    DIRECT,
    StudyConfig,
    SweepConfig,
    budget_study,
    eval_jobs,
    eval_path,
    eval_runs_and_seed,
    run_dir,
    static_evals,
    training_jobs,
)

IGNORED_BY_GIT = ("model_3.pt", "policy.onnx", "policy.pt", "events.out.tfevents.1.host.1.0", "git/main.diff", ".lock")
"""What else training leaves in a run folder."""
STUDY_OUTPUTS = [f"{t}.{ext}" for t in ("table1_curricula", "table2_ablation", "table3_motion", "table4_robustness",
                                        "table5_intrinsics") for ext in ("md", "csv")] + ["training_curves.png", "REPORT.md"]
SWEEP_OUTPUTS = ["budget_sweep.csv", "budget_sweep.png", "budget_sweep.md"]


@pytest.fixture(scope="module")
def git_root(repo_root) -> pathlib.Path:
    if subprocess.run(["git", "rev-parse"], cwd=repo_root, capture_output=True, check=False).returncode != 0:
        pytest.skip("the .gitignore rules need the repository's git")
    return pathlib.Path(repo_root)


def make_runs(cfg: StudyConfig, runs, fixture_curves: list[dict], rng: np.random.Generator) -> None:
    """Run folders as training leaves them: config.json, curves.csv (a rising reward, per seed), and the rest."""
    for run in runs:
        path = run_dir(cfg, run)
        tc = make_train_config("cpu", cfg.num_envs, cfg.budget_env_steps, run.curriculum, run.obs, seed=run.seed)
        atomic_write_json(path / "config.json", {"train": to_dict(tc), "git": git_revision(), **budget_record(tc, 1)})
        n = tc.total_iterations
        reward = np.linspace(0.0, 80.0, n) + rng.normal(0.0, 3.0, n)
        write_curves(path, [{**fixture_curves[-1], "iteration": i + 1, "env_steps": (i + 1) * tc.steps_per_iteration,
                             "Episode_Reward/total": reward[i]} for i in range(n)])
        for name in IGNORED_BY_GIT:
            (path / name).parent.mkdir(exist_ok=True)
            (path / name).write_bytes(b"not for git")
        (path.parent / f"{path.name}.log").write_text("training log\n")


def copy_evals(cfg: StudyConfig, jobs, committed: pathlib.Path) -> None:
    """The committed evaluations of the same names, made with `cfg`'s episodes and evaluation runs and seed."""
    for job in jobs:
        data = json.loads((committed / eval_path(cfg, job).name).read_text())
        runs, seed = eval_runs_and_seed(cfg, job)
        data["config"]["eval"].update(episodes=cfg.episodes, runs=runs, seed=seed)
        for metric in data["metrics"].values():
            metric["runs"] = metric["runs"][:runs]
        atomic_write_json(eval_path(cfg, job), data)


def fresh_clone(made: pathlib.Path, fresh: pathlib.Path, git_root: pathlib.Path, outputs: list[str]) -> list[str]:
    """Copy into `fresh` what git would keep of `made` were it under results/ (less the outputs); its files."""
    files = [p.relative_to(made).as_posix() for p in made.rglob("*") if p.is_file()]
    check = subprocess.run(["git", "check-ignore", "--no-index", "--stdin"], cwd=git_root, capture_output=True,
                           text=True, input="\n".join(f"results/{f}" for f in files), check=False)  # 1: none ignored
    ignored = {line.removeprefix("results/") for line in check.stdout.splitlines()}
    kept = [f for f in files if f not in ignored and pathlib.PurePath(f).name not in outputs]
    for f in kept:
        (fresh / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(made / f, fresh / f)
    return kept


def assert_same_outputs(made: pathlib.Path, fresh: pathlib.Path, outputs: list[str]) -> None:
    for name in outputs:
        a, b = (made / name).read_bytes(), (fresh / name).read_bytes()
        if name.endswith(".md") and b"\nGenerated " in a:  # but for the line saying when and at what commit
            a, b = ([ln for ln in x.splitlines() if not ln.startswith(b"Generated ")] for x in (a, b))
        assert a == b, name


def test_a_fresh_clone_rerenders_the_study(tmp_path, repo_root, git_root):
    from newton_servo.cli.reproduce import main

    made, fresh = tmp_path / "made" / "results", tmp_path / "fresh" / "results"
    cfg = StudyConfig(out=str(made), seeds=2, budget_env_steps=16 * 24 * 20, num_envs=16, episodes=200)
    fixture = read_curves(pathlib.Path(repo_root) / "tests" / "fixtures" / "run_direct_64")
    make_runs(cfg, training_jobs(cfg), fixture, np.random.default_rng(0))
    copy_evals(cfg, eval_jobs(cfg), pathlib.Path(repo_root) / "results" / "cpu_study" / "evals")
    shutil.copy2(pathlib.Path(repo_root) / "results" / "cpu_study" / "timing.json", made / "timing.json")
    assert main(["--report-only", "--out", str(made)]) == 0

    kept = fresh_clone(made, fresh, git_root, STUDY_OUTPUTS)
    run = f"runs/{DIRECT.run(0).name}"
    assert {f"{run}/config.json", f"{run}/curves.csv", "timing.json"} <= set(kept)
    assert not [f for f in kept if f.endswith((".pt", ".onnx", ".log", ".lock", ".diff")) or "tfevents" in f]
    assert len([f for f in kept if f.startswith("evals/")]) == len(eval_jobs(cfg))
    assert main(["--report-only", "--out", str(fresh)]) == 0
    assert_same_outputs(made, fresh, STUDY_OUTPUTS)


def test_a_fresh_clone_rerenders_the_budget_sweep(tmp_path, repo_root, git_root):
    from newton_servo.cli.budget_sweep import main

    made, fresh = tmp_path / "made" / "sweep", tmp_path / "fresh" / "sweep"
    committed = pathlib.Path(repo_root) / "results" / "budget_sweep"
    cfg = SweepConfig(out=str(made), budgets=(5_000_000, 10_000_000, 20_000_000), seeds=2, num_envs=4096)
    fixture = read_curves(pathlib.Path(repo_root) / "tests" / "fixtures" / "run_direct_64")
    for b in cfg.budgets:
        sub = budget_study(cfg, b)
        make_runs(sub, [DIRECT.run(s) for s in range(cfg.seeds)], fixture, np.random.default_rng(b))
        copy_evals(sub, static_evals(sub), committed / f"budget_{b}" / "evals")
    shutil.copy2(committed / "timing.json", made / "timing.json")
    assert main(["--report-only", "--out", str(made)]) == 0

    kept = fresh_clone(made, fresh, git_root, SWEEP_OUTPUTS)
    assert not [f for f in kept if f.endswith((".pt", ".onnx", ".log")) or "tfevents" in f]
    assert main(["--report-only", "--out", str(fresh)]) == 0
    assert_same_outputs(made, fresh, SWEEP_OUTPUTS)
