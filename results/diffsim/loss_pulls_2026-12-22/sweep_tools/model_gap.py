import sys, json
from newton_servo.evaluation.diff_model import model_evaluation
for name in sys.argv[1:]:
    d = f"/tmp/sweep/runs/{name}"
    m = json.load(open(f"{d}/eval_hard_static.json"))["metrics"]
    r = model_evaluation(f"{d}/model_best.pt", episodes=200)
    print(name, "raster", round(m["reward"]["mean"], 2), round(m["survival"]["mean"], 3), round(m["depth_error"]["mean"], 2), "| model", round(r["reward"], 2), round(r["survival"], 3), flush=True)
