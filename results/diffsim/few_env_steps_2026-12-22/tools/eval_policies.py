"""Each SHAC run's policy (model_best.pt) evaluated as PPO's checkpoints are here (hard static, rasterised, 100
episodes from seed 1000, the CPU): python eval_policies.py RUN_DIR..."""
import json, pathlib, sys
from newton_servo.evaluation.jobs import agent_setup
from newton_servo.evaluation.protocol import EvalConfig, evaluate_agent
for run in map(pathlib.Path, sys.argv[1:]):
    setup = agent_setup(str(run / "model_best.pt"), "cpu")
    res = evaluate_agent(setup.make_agent, setup.env_cfg, EvalConfig(episodes=100, runs=1, seed=1000, task=setup.task),
                         progress=False)
    m = {k: res["metrics"][k]["mean"] for k in ("reward", "success", "survival", "center_error", "depth_error")}
    lvl = m["success"] >= 0.38 and m["survival"] >= 0.97
    print(run.name, round(m["reward"], 2), round(m["success"], 3), round(m["survival"], 3), "LEVEL" if lvl else "", flush=True)
