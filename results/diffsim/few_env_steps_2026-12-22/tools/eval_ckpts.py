"""PPO's checkpoints up to a step count, each evaluated as the diffsim comparison does (hard static, rasterised,
100 episodes from seed 1000, the CPU): python eval_ckpts.py RUN_DIR MAX_ITERATION"""
import json, pathlib, sys
from newton_servo.evaluation.jobs import agent_setup
from newton_servo.evaluation.protocol import EvalConfig, evaluate_agent
from newton_servo.runio import list_checkpoints
run, top = pathlib.Path(sys.argv[1]), int(sys.argv[2])
steps = 1024 * 24
for it, path in sorted(list_checkpoints(run)):
    if it > top:
        continue
    out = run / "evals" / f"model_{it}.json"
    if not out.is_file():
        setup = agent_setup(str(path), "cpu")
        res = evaluate_agent(setup.make_agent, setup.env_cfg, EvalConfig(episodes=100, runs=1, seed=1000, task=setup.task),
                             progress=False)
        m = {k: res["metrics"][k]["mean"] for k in ("reward", "success", "survival", "center_error", "depth_error")}
        out.parent.mkdir(exist_ok=True)
        out.write_text(json.dumps(m))
    m = json.loads(out.read_text())
    lvl = m["success"] >= 0.38 and m["survival"] >= 0.97
    print(run.name, it, it * steps, round(m["reward"], 2), round(m["success"], 3), round(m["survival"], 3), "LEVEL" if lvl else "", flush=True)
