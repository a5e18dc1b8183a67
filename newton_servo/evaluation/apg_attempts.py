"""APG in attempts, each validated in the rasterised environment (`apg.attempts_time_s`, issue 29): short APG runs
from fresh initial policies until one flies at the level on validation episodes, within a time budget.

A single short APG run reaches the paper's level on most seeds, not all (results/diffsim/apg_5s_cpu_2026-12-24/:
25 of 32 in 5 s); a longer one is not better, because its windows' returns in the differentiable model keep rising
while its rasterised survival falls. So the budget buys attempts instead: attempt k trains `apg.time_limit_s` with
seed `seed + k * ATTEMPT_STRIDE` on the one warmed-up rollout (`train_apg(rollout=...)`: the kernels and graphs load
once), then its policy (`run_policy`) flies `apg.validation_episodes` hard-static episodes in the rasterised
environment, episode set VALIDATION_SEED (not an evaluation's). The run ends at the first
attempt whose validation success and survival reach `apg.validation_success` / `apg.validation_survival`, or when
another attempt, as long as the longest so far, would end past `apg.attempts_time_s`. The gradients still come from
the differentiable model alone; the rasterised environment only chooses, and its episodes' env-steps count in the
run's.

The run folder: `attempts/a<k>/` (each an APG run folder), `attempts.json` (rewritten after every attempt: seed,
training time, env-steps, validation, whether it passed, and which one was chosen), `config.json`, and the chosen
attempt's policy as the run's own (`model_best.pt`, `policy.onnx`, `policy.pt`, `curves.csv`), so the evaluation,
the exports and the studies take it as any run. The clock starts after the rollout's warm-up and the validation
environment's construction (both reported as `setup_s`, as a single run's warm-up is left out of its time).
"""

from __future__ import annotations

import dataclasses
import pathlib
import time

from newton_servo.config import TaskParams, replace, to_dict
from newton_servo.control.agents import PolicyAgent
from newton_servo.evaluation.protocol import EvalConfig, evaluate_agent
from newton_servo.rl.apg import apg_supported, make_rollout, train_apg
from newton_servo.rl.selection import BEST, run_policy
from newton_servo.rl.train_config import TrainConfig, recorded_config
from newton_servo.runio import RunError, atomic_write_bytes, atomic_write_json, git_revision
from newton_servo.sim.env import ServoEnv

ATTEMPT_STRIDE = 1_000_003
"""Attempt k of a run of seed s trains with seed s + k * ATTEMPT_STRIDE: far from the next runs' seeds and from the
evaluations' episode seeds (run r's batches draw from r * 100_003 + batch), so no attempt trains on a test episode."""
VALIDATION_SEED = 90_000
"""The validation's episode set (`train.py`'s evaluation runs are 0-4, the studies' from 1000 up)."""
ATTEMPTS = "attempts.json"


@dataclasses.dataclass
class AttemptsResult:
    run_dir: pathlib.Path
    attempts: list[dict]
    chosen: int
    train_wall_s: float
    """From the clock's start (after the setup) to the last attempt's validation."""
    setup_s: float

    @property
    def env_steps(self) -> int:
        """The attempts' training env-steps."""
        return sum(x["env_steps"] for x in self.attempts)

    @property
    def validation_env_steps(self) -> int:
        return sum(x["validation"]["env_steps"] for x in self.attempts)


def train_apg_attempts(cfg: TrainConfig, run_dir, print_every: int = 10, quiet: bool = False) -> AttemptsResult:
    """Train `cfg` (`apg.attempts_time_s` > 0) in validated attempts into the new run folder `run_dir` (module doc)."""
    apg_supported(cfg)
    a = cfg.apg
    if not a.attempts_time_s > 0.0:
        raise RunError(f"apg.attempts_time_s must be > 0 for attempts, got {a.attempts_time_s}")
    run_dir = pathlib.Path(run_dir)
    if (run_dir / "config.json").exists():
        raise RunError(f"{run_dir} already holds a run; choose another --run-dir")
    t_setup = time.perf_counter()
    rollout = make_rollout(cfg)
    rollout.warm_up(cfg.seed)
    eval_cfg = EvalConfig(episodes=a.validation_episodes, runs=1, seed=VALIDATION_SEED)
    env = ServoEnv(replace(cfg.env, num_envs=min(eval_cfg.episodes, eval_cfg.max_envs), task=TaskParams()))
    setup_s = time.perf_counter() - t_setup
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(run_dir / "config.json", {"train": to_dict(recorded_config(cfg, run_dir)), "git": git_revision(),
                                                "world_size": 1, "created": time.strftime("%Y-%m-%d %H:%M:%S")})
    if not quiet:
        print(f"[newton-servo] attempts of {a.time_limit_s:g} s within {a.attempts_time_s:g} s, each validated on "
              f"{a.validation_episodes} rasterised episodes (setup, not counted: {setup_s:.1f} s)", flush=True)
    attempts, longest, t0 = [], 0.0, time.perf_counter()
    while True:
        k = len(attempts)
        t_attempt = time.perf_counter()
        attempt_cfg = replace(cfg, seed=cfg.seed + k * ATTEMPT_STRIDE, apg=replace(a, attempts_time_s=0.0))
        result = train_apg(attempt_cfg, run_dir / "attempts" / f"a{k}", print_every, quiet=True, rollout=rollout)
        validation = validate(run_policy(result.run_dir), env, cfg, eval_cfg)
        passed = validation["success"] >= a.validation_success and validation["survival"] >= a.validation_survival
        longest = max(longest, time.perf_counter() - t_attempt)
        attempts.append({"attempt": k, "seed": attempt_cfg.seed, "train_s": round(result.train_wall_s, 3),
                         "iterations": result.iterations, "env_steps": result.env_steps, "validation": validation,
                         "passed": passed, "end_s": round(time.perf_counter() - t0, 3)})
        chosen = choose(attempts)
        atomic_write_json(run_dir / ATTEMPTS, {"attempts": attempts, "chosen": chosen, "setup_s": round(setup_s, 3),
                                               "validation_seed": VALIDATION_SEED})
        if not quiet:
            print(f"  attempt {k} (seed {attempt_cfg.seed}): {result.train_wall_s:.1f} s, {result.env_steps:,} "
                  f"env-steps; validation reward {validation['reward']:.2f}, success {validation['success']:.3f}, "
                  f"survival {validation['survival']:.3f}{' (passed)' if passed else ''} "
                  f"[{time.perf_counter() - t0:.1f} s]", flush=True)
        if passed or time.perf_counter() - t0 + longest > a.attempts_time_s:
            break
    wall = time.perf_counter() - t0
    adopt(run_dir / "attempts" / f"a{chosen}", run_dir)
    return AttemptsResult(run_dir, attempts, chosen, wall, setup_s)


def validate(checkpoint: pathlib.Path, env: ServoEnv, cfg: TrainConfig, eval_cfg: EvalConfig) -> dict:
    """`checkpoint`'s policy on the validation episodes: reward, success, survival and the env-steps they took."""
    agent = PolicyAgent(checkpoint, cfg.env.device)
    result = evaluate_agent(lambda _env: agent, cfg.env, eval_cfg, progress=False, env=env)
    m = {key: result["metrics"][key]["mean"] for key in ("reward", "success", "survival", "episode_length")}
    return {"reward": m["reward"], "success": m["success"], "survival": m["survival"],
            "env_steps": int(round(m["episode_length"] * eval_cfg.episodes * eval_cfg.runs)),
            "wall_s": round(result["wall_s"], 3)}


def choose(attempts: list[dict]) -> int:
    """The run's attempt: the first that passed its validation, else the one of the highest validation reward."""
    passed = [x["attempt"] for x in attempts if x["passed"]]
    if passed:
        return passed[0]
    return max(attempts, key=lambda x: x["validation"]["reward"])["attempt"]


def adopt(attempt_dir: pathlib.Path, run_dir: pathlib.Path) -> None:
    """The chosen attempt's policy as the run's own: its `run_policy` checkpoint as `model_best.pt`, its exports and
    curves (each written atomically: a crash leaves no half-written file)."""
    sources = {BEST: run_policy(attempt_dir), "policy.onnx": attempt_dir / "policy.onnx",
               "policy.pt": attempt_dir / "policy.pt", "curves.csv": attempt_dir / "curves.csv"}
    for name, source in sources.items():
        atomic_write_bytes(run_dir / name, source.read_bytes())
