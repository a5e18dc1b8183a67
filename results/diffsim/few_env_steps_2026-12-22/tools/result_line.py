"""One line of results.txt: a SHAC run's training (from its log) and train.py's evaluation.
python result_line.py RUN_DIR LOG NAME SEED"""
import json
import re
import sys

d, log, name, s = sys.argv[1:]
m = json.load(open(f"{d}/eval_hard_static.json"))["metrics"]
t = re.search(r"trained in ([0-9.]+) s \(([0-9]+) iterations, ([0-9,]+) env-steps", open(log).read())
r = {k: round(m[k]["mean"], 4) for k in ("reward", "success", "survival", "depth_error", "center_error")}
print(name, s, t.group(1), t.group(2), t.group(3), r, "LEVEL" if r["success"] >= 0.38 and r["survival"] >= 0.97 else "",
      flush=True)
