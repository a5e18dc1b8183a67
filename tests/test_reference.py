"""Behaviour pinned by the reference fixtures (tests/reference.py, made before the package was split into layers):
the traces replay bit for bit, the fixture run folder evaluates to its recorded numbers, the tuners' numbers are
unchanged, and the committed study's and budget sweeps' tables re-render from their evaluation files."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest

from conftest import make_env
from reference import CEM_SCORE, FIXTURES, GRADIENT, TRACES, cem_score, gradient, record_trace, run_eval

NUMBERS = json.loads((FIXTURES / "reference_numbers.json").read_text())


@pytest.mark.parametrize("name", list(TRACES))
def test_trace_replays_bit_for_bit(name):
    spec = TRACES[name]
    ref = np.load(FIXTURES / f"trace_{name}.npz")
    env = make_env(spec["num_envs"], "cpu", seed=spec["seed"], **spec["changes"])
    got = record_trace(env, ref["actions"])
    for key in ("policy", "critic", "reward", "done", "time_out", "log"):
        np.testing.assert_array_equal(got[key], ref[key], err_msg=key)
    assert ref["done"].sum() > 50 and (name == "default" or ref["time_out"].sum() > 0)  # resets happen in the trace


def test_fixture_run_evaluates_to_its_recorded_numbers():
    """To 1e-4 (relative): the environment replays bit for bit (the traces above), but torch's CPU matrix kernels
    round the policy's last bits differently from one CPU make to another (Intel, AMD), and the metrics sum them.
    `lock` and the re-acquisition metrics (issue 27; NaN without a re-acquisition) were added later, from an AMD machine."""
    got, want = run_eval(), NUMBERS["run_eval"]
    assert got.keys() == want.keys()
    for name, stats in want.items():
        assert got[name].keys() == stats.keys(), name
        for key, value in stats.items():
            assert got[name][key] == pytest.approx(value, rel=1e-4, abs=1e-7, nan_ok=True), (name, key)  # seen: 1.2e-5


def test_tuners_give_their_recorded_numbers():
    assert cem_score() == NUMBERS["cem_score"], CEM_SCORE
    assert cem_score(crn=False) == NUMBERS["cem_score_fresh"], CEM_SCORE
    assert gradient() == NUMBERS["gradient"], GRADIENT


@pytest.mark.parametrize("out", ["results/study_2026-12-15", "results/cpu_study", "results/study_gpu_h200_2026-12-22",
                                 "results/study_gpu_h100_2026-12-22"])
def test_committed_study_tables_rerender_from_its_evaluations(repo_root, out):
    from newton_servo.study.jobs import StudyConfig
    from newton_servo.study.report import build_tables

    folder = pathlib.Path(repo_root) / out
    tables = build_tables(StudyConfig(out=str(folder), seeds=5))
    assert len(tables) == 5
    for name, (md, csv_text) in tables.items():
        assert (folder / f"{name}.md").read_text() == md + "\n", name
        assert (folder / f"{name}.csv").read_bytes() == csv_text.encode(), name


@pytest.mark.parametrize("out, budgets, seeds", [
    ("results/budget_sweep", (5_000_000, 10_000_000, 20_000_000, 40_000_000, 80_000_000), 5),
    ("results/budget_sweep_more_seeds", (20_000_000, 40_000_000), 15),
])
def test_committed_budget_sweeps_rerender_from_their_evaluations(repo_root, out, budgets, seeds):
    from newton_servo.study.jobs import SweepConfig
    from newton_servo.study.sweep import sweep_table

    folder = pathlib.Path(repo_root) / out
    md, csv_text, smallest, _ = sweep_table(SweepConfig(out=str(folder), budgets=budgets, seeds=seeds, num_envs=4096))
    assert (folder / "budget_sweep.csv").read_bytes() == csv_text.encode()
    assert md in (folder / "budget_sweep.md").read_text() and smallest == (80_000_000 if seeds == 5 else 20_000_000)
