"""Policies evaluated as the diffsim comparison does (hard static, rasterised, 100 episodes from seed 1000, the CPU).
  python eval_protocol.py checkpoints RUN_DIR MAX_ITERATION   PPO's checkpoints up to an iteration (cached in evals/)
  python eval_protocol.py best RUN_DIR...                     each SHAC run's policy (model_best.pt)"""
import json
import pathlib
import sys

from newton_servo.evaluation.jobs import agent_setup
from newton_servo.evaluation.protocol import EvalConfig, evaluate_agent
from newton_servo.runio import list_checkpoints

KEYS = ("reward", "success", "survival", "center_error", "depth_error")


def evaluate(checkpoint: pathlib.Path) -> dict:
    setup = agent_setup(str(checkpoint), "cpu")
    res = evaluate_agent(setup.make_agent, setup.env_cfg, EvalConfig(episodes=100, runs=1, seed=1000, task=setup.task),
                         progress=False)
    return {k: res["metrics"][k]["mean"] for k in KEYS}


def line(*head, m: dict) -> str:
    level = m["success"] >= 0.38 and m["survival"] >= 0.97
    return " ".join(map(str, (*head, round(m["reward"], 2), round(m["success"], 3), round(m["survival"], 3),
                              "LEVEL" if level else "")))


if sys.argv[1] == "checkpoints":
    run, top = pathlib.Path(sys.argv[2]), int(sys.argv[3])
    for it, path in sorted(list_checkpoints(run)):
        if it > top:
            continue
        out = run / "evals" / f"model_{it}.json"
        if not out.is_file():
            out.parent.mkdir(exist_ok=True)
            out.write_text(json.dumps(evaluate(path)))
        print(line(run.name, it, it * 1024 * 24, m=json.loads(out.read_text())), flush=True)
else:
    for run in map(pathlib.Path, sys.argv[2:]):
        print(line(run.name, m=evaluate(run / "model_best.pt")), flush=True)
