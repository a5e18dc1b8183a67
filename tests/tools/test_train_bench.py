"""`bench.py --train`'s rows (`newton_servo.tools.train_bench`): one training row per setting and repeat, alternated,
with the measured parts of an iteration adding up and the loop's time outside them."""

from __future__ import annotations

import pytest

from newton_servo.tools.train_bench import format_train_rows, run_train_bench


def test_training_rows_alternate_the_fused_losses_and_add_up():
    rows = run_train_bench("cpu", counts=(32,), iterations=2, min_s=0.05, progress=None, fused=(False, True),
                           repeats=2)
    assert [r["fused_losses"] for r in rows] == [False, True, False, True]
    for r in rows:
        assert r["num_envs"] == 32 and r["samples_per_iteration"] == 24 * 32
        assert r["collect_ms"] > 0 and r["update_ms"] > 0
        assert r["iteration_ms"] == pytest.approx(r["collect_ms"] + r["update_ms"], rel=0.5)
        assert r["train_env_steps_per_s"] == pytest.approx(r["samples_per_iteration"] / r["iteration_ms"] * 1e3)
        assert r["outside_ms"] >= 0.0
    table = format_train_rows(rows, "test machine").splitlines()
    assert sum(line.startswith("| 32 |") for line in table) == 4
    assert sum("| fused |" in line for line in table) == 2
