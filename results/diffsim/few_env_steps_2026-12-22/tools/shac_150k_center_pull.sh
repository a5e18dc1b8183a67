#!/bin/bash
# usage: runcp.sh NAME WEIGHT SEED...  (the 153,600 env-step recipe + apg.center_pull)
name=$1; w=$2; shift 2
cd "$(git rev-parse --show-toplevel)"
for s in "$@"; do
  d=/tmp/fewer/runs/${name}_s$s
  [ -f $d/eval_hard_static.json ] && continue
  rm -rf $d
  .venv/bin/python scripts/train.py --algorithm shac --config configs/shac_150k.json --num-envs 8 --seed $s --set apg.center_pull=$w --run-dir $d --print-every 100 > /tmp/fewer/runs/${name}_s$s.log 2>&1
  .venv/bin/python - "$d" $name "$s" <<'PY' >> /tmp/fewer/results_cp.txt
import json, sys, re
d, name, s = sys.argv[1:]
m = json.load(open(f"{d}/eval_hard_static.json"))["metrics"]
log = open(f"/tmp/fewer/runs/{name}_s{s}.log").read()
t = re.search(r"trained in ([0-9.]+) s \(([0-9]+) iterations, ([0-9,]+) env-steps", log)
r = {k: round(m[k]["mean"], 4) for k in ("reward", "success", "survival", "depth_error", "center_error")}
lvl = r["success"] >= 0.38 and r["survival"] >= 0.97
print(name, s, t.group(1), t.group(2), t.group(3), r, "LEVEL" if lvl else "", flush=True)
PY
done
