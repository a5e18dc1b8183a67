"""The claims' tests: equivalence (TOST), non-inferiority and difference tests against scipy's t-tests, their
verdicts on fabricated studies (absence of evidence is 'not shown'), and their power against textbook values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fake_study import default_value, write_study
from scipy import stats

from newton_servo.study.claims import EQUIVALENCE_MARGIN_PCT, check_claims
from newton_servo.study.jobs import DIRECT, LEARNED_METHODS, Method, StudyConfig
from newton_servo.study.report import claim_tests_table
from newton_servo.study.stats import KINDS, MAX_RUNS, Inference, Spread, infer

A = np.array([90.1, 91.3, 89.2, 90.8, 90.4])
B = np.array([89.0, 90.9, 88.1, 90.2, 89.1])


def test_each_test_is_the_t_test_it_says():
    m = 1.5

    def welch(x, y, alt):
        return stats.ttest_ind(x, y, equal_var=False, alternative=alt).pvalue

    def paired(x, y, alt):
        return stats.ttest_rel(x, y, alternative=alt).pvalue

    for is_paired, t in ((False, welch), (True, paired)):
        p = {kind: infer(kind, A, B, m, is_paired).p for kind in KINDS}
        assert p["difference"] == pytest.approx(t(A, B, "two-sided"))
        assert p["equivalence"] == pytest.approx(max(t(A + m, B, "greater"), t(A - m, B, "less")))
        assert p["noninferiority"] == pytest.approx(t(A + m, B, "greater"))
        assert p["inferiority"] == pytest.approx(t(A + m, B, "less"))
        assert p["beyond"] == pytest.approx(t(A - m, B, "greater"))  # the estimate is positive: beyond +m
    one = infer("equivalence", A - B, margin=m)
    assert one.p == pytest.approx(infer("equivalence", A, B, m, paired=True).p) and one.design == "one sample"
    assert infer("difference", A, B).runs == "5 vs 5" and infer("difference", A, B, paired=True).runs == "5 pairs"
    with pytest.raises(ValueError):
        infer("difference", A, B[:4], paired=True)
    # a pair with a non-finite run on either side is dropped; fewer than two pairs: no verdict
    x, y = np.append(A, np.nan), np.append(B, 3.0)
    assert infer("difference", x, y, paired=True).p == pytest.approx(infer("difference", A, B, paired=True).p)
    assert math.isnan(infer("difference", [1.0, np.nan], [1.0, 2.0], paired=True).p)


SHAPE = np.array([1.0, -1.0, 0.5, -0.5, 0.0])
"""Deviations of the runs from their mean (mean 0, std 0.79)."""


def study(tmp_path, name: str, rewards: dict[Method, tuple[float, float]]) -> StudyConfig:
    """A fabricated study whose static rewards of `rewards`' methods are mean + spread x SHAPE run by run (Direct's
    the other way round, so that their differences spread too), the rest made up."""

    def value(job, metric, run, episode_set):
        if metric != "reward" or job.condition != "static" or job.method not in rewards:
            return default_value(job, metric, run, episode_set)
        mean, sd = rewards[job.method]
        return mean + sd * (SHAPE[::-1] if job.method == DIRECT else SHAPE)[run]

    cfg = StudyConfig(out=str(tmp_path / name), seeds=5)
    write_study(cfg, value)
    return cfg


def test_comparable_and_not_needed_are_decided_by_evidence_not_its_absence(tmp_path):
    no_depth, others = Method("direct", "no_depth"), LEARNED_METHODS[1:]
    cases = {  # (Direct and No Depth, the other curricula): comparable, depth not needed
        "noisy": ({DIRECT: (90.0, 0.1), no_depth: (90.3, 8.0)}, (90.3, 8.0), "not shown", "not shown"),
        "tight": ({DIRECT: (90.0, 0.1), no_depth: (90.3, 0.1)}, (90.3, 0.1), "holds", "holds"),
        "beyond": ({DIRECT: (90.0, 0.1), no_depth: (80.0, 0.1)}, (95.0, 0.1), "contradicted", "contradicted"),
    }
    for name, (fixed, other, comparable, not_needed) in cases.items():
        cfg = study(tmp_path, name, {**fixed, **dict.fromkeys(others, other)})
        verdicts, tests = check_claims(cfg)
        assert verdicts[0][0].startswith("Comparable") and verdicts[0][1] == comparable, (name, verdicts[0])
        assert verdicts[3][0].startswith("Depth") and verdicts[3][1] == not_needed, (name, verdicts[3])
        depth = [t.result for t in tests if t.claim == verdicts[3][0]]
        assert [r.kind for r in depth] == ["noninferiority", "inferiority"] and all(r.paired for r in depth)
        assert depth[0].margin == pytest.approx(EQUIVALENCE_MARGIN_PCT / 100 * 90.0)
        if name == "noisy":  # 0.3 is well within the margin (1.8), but 5 runs this spread cannot show it
            tost = next(t.result for t in tests if t.comparison == "Visual PPO vs Direct PPO, static reward")
            assert tost.kind == "equivalence" and tost.estimate == pytest.approx(0.3) and tost.reachable
            assert tost.p > 0.05 and tost.runs_for_power() > 5  # the report says how many would do
            table = claim_tests_table(tests)
            assert table.count("\n") == len(tests) + 1 and "| Comparable nominal results" in table
            assert "runs for 80 % power" in table.splitlines()[0]


def test_power_matches_textbook_values():
    # two samples, effect size d = 1, two-sided alpha 0.05: 17 per group for 80 % (noncentral t; 0.807 at 17)
    diff = Inference("difference", 1.0, math.nan, Spread((1.0, 1.0), (5, 5)), 0.1)
    assert diff.runs_for_power() == 17 and diff.power(17) == pytest.approx(0.807, abs=1e-3) and diff.power(16) < 0.8
    # one sample, d = 0.5: normal approximation n = ((z_0.975 + z_0.8) / 0.5)^2 = 31.4; noncentral t (G*Power) 34
    one = Inference("difference", 0.5, math.nan, Spread((1.0,), (5,)), 0.1)
    assert one.runs_for_power() == 34
    # TOST, true difference 0, margins +-0.5 sd, two samples: the normal approximation gives
    # 2 (z_0.95 + z_0.9)^2 / 0.5^2 = 68.5 per group; with the t distribution a run or two more
    z = stats.norm.ppf
    normal = 2 * (z(0.95) + z(0.9)) ** 2 / 0.5**2
    tost = Inference("equivalence", 0.0, 0.5, Spread((1.0, 1.0), (5, 5)), 0.1)
    assert normal == pytest.approx(68.5, abs=0.1) and math.ceil(normal) <= tost.runs_for_power() <= math.ceil(normal) + 2
    # the TOST's power by simulation, one sample, at the observed sizes
    rng = np.random.default_rng(0)
    sims = rng.normal(0.2, 1.0, (4000, 8))
    hits = np.mean([infer("equivalence", x, margin=1.0).p < 0.05 for x in sims])
    assert Inference("equivalence", 0.2, 1.0, Spread((1.0,), (8,)), 0.1).power() == pytest.approx(hits, abs=0.025)
    # non-inferiority is one-sided: d + m = 1 sd needs the one-sided count (G*Power: 14), fewer than the two-sided 17
    ni = Inference("noninferiority", 0.0, 1.0, Spread((1.0, 1.0), (5, 5)), 0.1)
    assert ni.runs_for_power() == 14


def test_power_rises_with_runs_and_says_where_it_cannot():
    r = Inference("difference", 0.3, math.nan, Spread((1.0, 2.0), (5, 5)), 0.5)
    p = np.asarray(r.power(np.arange(2, 200)))
    assert np.all(np.diff(p) > 0) and p[0] > 0.025
    cases = [("difference", 0.0, math.nan, "n/a"),  # no effect to detect
             ("equivalence", 2.0, 1.0, "n/a"), ("beyond", 0.5, 1.0, "n/a"),  # on the wrong side of the margin
             ("noninferiority", -2.0, 1.0, "n/a"), ("inferiority", 0.0, 1.0, "n/a"),
             ("difference", 0.01, math.nan, f">{MAX_RUNS}"), ("equivalence", 0.99, 1.0, f">{MAX_RUNS}")]
    for kind, d, m, text in cases:
        assert Inference(kind, d, m, Spread((1.0,), (5,)), 0.5).runs_text() == text, (kind, d)
    flat = infer("difference", [1.0, 1.0, 1.0], [2.0, 2.0, 2.0])
    assert flat.p == 0.0 and math.isnan(flat.power()) and flat.runs_text() == "n/a"  # no spread: certain, no power
    assert math.isnan(infer("equivalence", [1.0], margin=1.0).power())
