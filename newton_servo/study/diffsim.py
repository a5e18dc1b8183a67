"""The differentiable-simulation comparison (issue 29, `scripts/diffsim_study.py`): APG, SHAC and PPO over seeds, each
run's checkpoints evaluated along the way with the standard protocol (hard static, rasterised, the run's own realism),
so that reward and success can be read against wall-clock and against env-steps.

Resumable at the grain of a run and of a checkpoint's evaluation: a finished run (its exported policy) and an
evaluated checkpoint (its JSON) are kept; a run found unfinished is trained again from the start (APG runs are not
resumable, PPO's are but the wall-clock of a resumed run would not be one run's). Everything lands under `out`:
`runs/<realism>/<method>_seed<k>/` (the run folders, their `evals/`), `curves_<realism>.csv`, `summary_<realism>.json`,
`curves_<realism>.png` and `REPORT.md`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import shutil
import time

import numpy as np

from newton_servo.config import REPO_ROOT, default_num_envs
from newton_servo.devices import machine_name
from newton_servo.runio import atomic_write_json, list_checkpoints, read_curves, short_revision

METHODS = ("apg", "shac", "ppo")
PAPER_SUCCESS, PAPER_SURVIVAL = 0.38, 0.97
"""The paper's level on the hard static task (issue 29's target)."""


@dataclasses.dataclass(frozen=True)
class DiffsimConfig:
    out: pathlib.Path = REPO_ROOT / "results" / "diffsim"
    methods: tuple[str, ...] = METHODS
    seeds: tuple[int, ...] = (0, 1, 2)
    realism: str = "ideal"
    device: str = "cpu"
    diff_num_envs: int = 512
    """Environments of an APG or SHAC run (its windows on the tape)."""
    diff_iterations: int = 180
    """Windows of an APG or SHAC run."""
    ppo_budget: int = 12_000_000
    """Env-steps of a PPO run (the CPU main job's)."""
    checkpoints: int = 6
    """Checkpoints evaluated along each run, evenly spaced (the last is the run's end)."""
    episodes: int = 100
    eval_seed: int = 1000
    overrides: dict = dataclasses.field(default_factory=dict)
    """Config fields (dotted) of every APG and SHAC run, e.g. {"apg.learning_rate": 1e-3}."""


def run_dir_of(cfg: DiffsimConfig, method: str, seed: int) -> pathlib.Path:
    return pathlib.Path(cfg.out) / "runs" / cfg.realism / f"{method}_seed{seed}"


def _train_config(cfg: DiffsimConfig, method: str, seed: int):
    from newton_servo.rl.train_config import make_train_config  # noqa: PLC0415 (defers torch)

    if method == "ppo":
        n = default_num_envs(cfg.device)
        probe = make_train_config(cfg.device, n, cfg.ppo_budget, "visual", "full", "rasterised", seed, None,
                                  realism=cfg.realism)
        every = max(1, math.ceil(probe.total_iterations / cfg.checkpoints))
        return make_train_config(cfg.device, n, cfg.ppo_budget, "visual", "full", "rasterised", seed, None,
                                 save_interval=every, realism=cfg.realism)
    every = max(1, math.ceil(cfg.diff_iterations / cfg.checkpoints))
    return make_train_config(cfg.device, cfg.diff_num_envs, cfg.diff_num_envs * 64 * cfg.diff_iterations, "visual",
                             "full", "rasterised", seed, None, iterations=cfg.diff_iterations, save_interval=every,
                             overrides={"algorithm": method, **cfg.overrides}, realism=cfg.realism)


def train_run(cfg: DiffsimConfig, method: str, seed: int, log=print) -> pathlib.Path:
    """Train one run unless it finished before (module doc)."""
    run_dir = run_dir_of(cfg, method, seed)
    if (run_dir / "policy.onnx").is_file():
        return run_dir
    if run_dir.exists():
        log(f"[diffsim] {run_dir.name}: unfinished, trained again")
        shutil.rmtree(run_dir)
    tcfg = _train_config(cfg, method, seed)
    log(f"[diffsim] {cfg.realism} {method} seed {seed}: {tcfg.total_iterations} iterations of {tcfg.env.num_envs} "
        f"environments ({tcfg.env_steps_total():,} env-steps)")
    if method == "ppo":
        from newton_servo.rl.train import train_job  # noqa: PLC0415 (defers newton and rsl-rl)

        train_job(tcfg, run_dir, print_every=10 ** 9)
    else:
        from newton_servo.rl.apg import train_apg  # noqa: PLC0415 (defers warp and newton)

        train_apg(tcfg, run_dir, quiet=True)
    return run_dir


def evaluate_checkpoints(cfg: DiffsimConfig, run_dir: pathlib.Path, log=print) -> list[dict]:
    """Each checkpoint's evaluation (hard static, rasterised, `episodes` from `eval_seed`), cached in `evals/`, with
    its iteration, env-steps and training wall-clock (the iterations' own time, summed from curves.csv); for APG and
    SHAC also the same episodes flown in the differentiable model (`model_reward`, `model_survival`)."""
    from newton_servo.evaluation.jobs import agent_setup  # noqa: PLC0415 (defers newton and rsl-rl)
    from newton_servo.evaluation.protocol import EvalConfig, evaluate_agent  # noqa: PLC0415

    curves = {int(r["iteration"]): r for r in read_curves(run_dir)}
    wall = np.cumsum([curves[k]["collect_s"] + curves[k]["learn_s"] for k in sorted(curves)])
    wall_at = dict(zip(sorted(curves), wall, strict=True))
    rows = []
    for it, path in sorted(list_checkpoints(run_dir)):
        out = run_dir / "evals" / f"model_{it}.json"
        if not out.is_file():
            setup = agent_setup(str(path), cfg.device)
            res = evaluate_agent(setup.make_agent, setup.env_cfg,
                                 EvalConfig(episodes=cfg.episodes, runs=1, seed=cfg.eval_seed, task=setup.task),
                                 progress=False)
            m = {k: res["metrics"][k]["mean"] for k in ("reward", "success", "survival", "center_error",
                                                         "depth_error")}
            out.parent.mkdir(exist_ok=True)
            atomic_write_json(out, m)
            log(f"[diffsim] {run_dir.name} iteration {it}: reward {m['reward']:.2f}, success {m['success']:.3f}, "
                f"survival {m['survival']:.2f}")
        m = json.loads(out.read_text())
        if run_dir.name.split("_")[0] != "ppo" and "model_reward" not in m:  # the gap's other side
            from newton_servo.evaluation.diff_model import model_evaluation  # noqa: PLC0415 (defers warp)

            model = model_evaluation(path, cfg.episodes, cfg.eval_seed, cfg.device)
            m.update({"model_reward": model["reward"], "model_survival": model["survival"]})
            atomic_write_json(out, m)
        rows.append({"iteration": it, "env_steps": int(curves[it]["env_steps"]), "wall_s": float(wall_at[it]), **m})
    return rows


def run_study(cfg: DiffsimConfig, log=print) -> dict:
    """Train and evaluate every method and seed (resumable), then write the curves, summary, figure and report."""
    t0 = time.time()
    table = []
    for method in cfg.methods:
        for seed in cfg.seeds:
            run_dir = train_run(cfg, method, seed, log)
            for row in evaluate_checkpoints(cfg, run_dir, log):
                table.append({"method": method, "seed": seed, **row})
    from newton_servo.study.diffsim_report import write_outputs  # noqa: PLC0415

    summary = write_outputs(cfg, table, machine_name(cfg.device), short_revision())
    log(f"[diffsim] {cfg.realism}: done in {time.time() - t0:.0f} s -> {cfg.out}")
    return summary


def at_paper_level(row: dict) -> bool:
    return row["success"] >= PAPER_SUCCESS and row["survival"] >= PAPER_SURVIVAL
