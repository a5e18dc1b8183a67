"""The paired design: run k of every method meets episode set k (the same reset seeds), the study checks each file
against its own seed, and the claims' tests pair two methods' runs exactly where their files show it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from fake_study import default_value, write_study
from scipy import stats

from newton_servo.config import EnvConfig
from newton_servo.evaluation import protocol
from newton_servo.runio import RunError, atomic_write_json
from newton_servo.study.claims import check_claims
from newton_servo.study.evaluations import check_eval_settings, check_finished_evals, eval_config
from newton_servo.study.jobs import CLASSICAL_2D, CLASSICAL_3D, DIRECT, VISUAL, EvalJob, Method, StudyConfig, eval_path
from newton_servo.study.stats import paired_runs, run_values


def reset_seeds(cfg: StudyConfig, job: EvalJob, monkeypatch) -> list[list[int]]:
    """The reset seeds the protocol gives the environment in each run of `job`'s evaluation (nothing is stepped)."""
    ecfg = eval_config(cfg, job)
    batch = min(ecfg.episodes, ecfg.max_envs)
    seen: list[int] = []

    def rollout(env, agent, seed, recorder=None):
        seen.append(seed)
        return np.zeros((batch, 1))

    class Env:
        num_envs = batch

        def set_task_params(self, task):
            pass

        def set_conditions(self, conditions):
            pass

    monkeypatch.setattr(protocol, "rollout_first_episodes", rollout)
    monkeypatch.setattr(protocol, "run_metrics", lambda records, *dt: {})
    monkeypatch.setattr(protocol, "summarise", lambda per_run: {})
    protocol.evaluate_agent(lambda env: None, EnvConfig(device="cpu"), ecfg, progress=False, env=Env())
    chunks = -(-cfg.episodes // batch)
    return [seen[i:i + chunks] for i in range(0, len(seen), chunks)]


def test_run_k_of_every_method_meets_episode_set_k(monkeypatch):
    cfg = StudyConfig(seeds=3, episodes=2500)  # 3 batches of 1000 environments a run
    classical = reset_seeds(cfg, EvalJob(CLASSICAL_3D, "helix"), monkeypatch)
    assert len(classical) == 3 and all(len(run) == 3 for run in classical)
    assert reset_seeds(cfg, EvalJob(CLASSICAL_2D, "static"), monkeypatch) == classical  # every controller, condition
    for k in range(cfg.seeds):
        for method, cond in ((DIRECT, "static"), (VISUAL, "dropout"), (Method("direct", "no_depth"), "static")):
            assert reset_seeds(cfg, EvalJob(method, cond, k), monkeypatch) == [classical[k]]
    assert len({s for run in classical for s in run}) == 9  # the runs' episodes differ from one another
    # several runs of a policy: each seed's a block of episode sets of its own
    several = dataclasses.replace(cfg, policy_runs=2)
    blocks = [reset_seeds(several, EvalJob(DIRECT, "static", k), monkeypatch) for k in range(3)]
    assert blocks[0][0] == classical[0] and len({s for b in blocks for run in b for s in run}) == 3 * 2 * 3


def test_each_file_is_checked_against_its_own_seed(tmp_path):
    cfg = StudyConfig(out=str(tmp_path), seeds=3, episodes=4)

    def write(job, seed, runs):
        atomic_write_json(eval_path(cfg, job), {"config": {"eval": {"episodes": 4, "runs": runs, "seed": seed}}})
        return eval_path(cfg, job)

    learned, controller = EvalJob(DIRECT, "static", 2), EvalJob(CLASSICAL_2D, "static")
    write(learned, 1002, 1)
    write(controller, 1000, 3)
    check_finished_evals(cfg, [learned, controller])
    write(learned, 1000, 1)  # an older study: every policy from 1000, the controllers from 2000
    write(controller, 2000, 3)
    check_finished_evals(cfg, [learned, controller])
    for job, seed, runs in ((learned, 1001, 1), (controller, 1002, 3), (controller, 1000, 2)):
        write(job, seed, runs)  # another seed's episode set, or another number of runs
        with pytest.raises(RunError, match="was evaluated with"):
            check_finished_evals(cfg, [job])
    with pytest.raises(RunError, match="was evaluated with"):  # without the legacy seeds given, only the study's
        check_eval_settings(cfg, write(controller, 2000, 3), 3, 1000)


def test_tests_are_paired_where_the_files_show_it(tmp_path):
    """With a large episode-set effect, the paired test sees a method's small edge that Welch's cannot; an older
    study folder (one episode set for every policy) is compared unpaired, and reports."""
    sets = {s: 10.0 * np.sin(s) for s in range(990, 2010)}  # the episode set moves every method's reward a lot

    def value(job, metric, run, episode_set):
        edge = 0.5 if job.method == VISUAL else 0.0
        noise = 10.0 * (default_value(job, "success", run, episode_set) - 0.5)  # 0 +- 0.1, each run its own
        return 90.0 + edge + sets[episode_set] + noise if metric == "reward" else 0.5 + noise

    paired_cfg = StudyConfig(out=str(tmp_path / "paired"), seeds=5)
    old_cfg = StudyConfig(out=str(tmp_path / "old"), seeds=5)
    write_study(paired_cfg, value)
    write_study(old_cfg, value, legacy=True)
    assert paired_runs(paired_cfg, VISUAL, DIRECT) and paired_runs(paired_cfg, DIRECT, CLASSICAL_3D)
    assert paired_runs(paired_cfg, DIRECT, CLASSICAL_2D, ("helix", "static"))
    assert not paired_runs(old_cfg, VISUAL, DIRECT)  # one episode set for all: nothing to pair
    assert not paired_runs(old_cfg, DIRECT, CLASSICAL_3D)  # other episode sets
    (tmp_path / "paired" / "evals" / "visual-full-s3__static.json").unlink()
    assert not paired_runs(paired_cfg, VISUAL, DIRECT)  # a file missing: nothing shows the pairing
    write_study(paired_cfg, value)

    tests = {cfg.out: check_claims(cfg)[1] for cfg in (paired_cfg, old_cfg)}
    for out, design in ((paired_cfg.out, True), (old_cfg.out, False)):
        two = [t for t in tests[out] if " vs " in t.comparison]
        assert two and all(t.result.paired is design for t in two), out
    v, d = run_values(paired_cfg, VISUAL, "static", "reward"), run_values(paired_cfg, DIRECT, "static", "reward")
    visual = next(t.result for t in tests[paired_cfg.out] if t.comparison == "Visual PPO vs Direct PPO, static reward")
    assert visual.kind == "equivalence" and visual.runs == "5 pairs"
    margin = visual.margin
    assert visual.p == pytest.approx(max(stats.ttest_rel(v + margin, d, alternative="greater").pvalue,
                                         stats.ttest_rel(v - margin, d, alternative="less").pvalue))
    assert visual.p < 0.05  # within +-2 % of Direct, shown run by run
    old = next(t.result for t in tests[old_cfg.out] if t.comparison == "Visual PPO vs Direct PPO, static reward")
    assert old.runs == "5 vs 5" and not old.paired
    welch = max(stats.ttest_ind(v + margin, d, equal_var=False, alternative="greater").pvalue,
                stats.ttest_ind(v - margin, d, equal_var=False, alternative="less").pvalue)
    assert welch > 0.05  # the same runs unpaired: the episode sets' spread hides the edge
