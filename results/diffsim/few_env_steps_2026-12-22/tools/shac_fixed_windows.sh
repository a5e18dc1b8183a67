#!/bin/bash
# usage: run.sh NAME NUM_ENVS ITERATIONS "SETS" SEED...  (SHAC, the 60 s recipe, fixed window count, no time limit)
name=$1; n=$2; iters=$3; sets=$4; shift 4
cd "$(git rev-parse --show-toplevel)"
for s in "$@"; do
  d=/tmp/fewer/runs/${name}_s$s
  [ -f $d/eval_hard_static.json ] && continue
  rm -rf $d; mkdir -p /tmp/fewer/runs
  args=""; for kv in $sets; do args="$args --set $kv"; done
  .venv/bin/python scripts/train.py --algorithm shac --config configs/shac_60s.json --num-envs $n --seed $s \
     --set iterations=$iters --set apg.time_limit_s=0 $args --run-dir $d --print-every 50 > /tmp/fewer/runs/${name}_s$s.log 2>&1
  .venv/bin/python - "$d" "$name" "$s" <<'PY' >> /tmp/fewer/results.txt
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
