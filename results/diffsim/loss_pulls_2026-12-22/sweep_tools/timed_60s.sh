#!/bin/bash
# usage: run.sh NAME "SETS" SEED...   (one at a time, 2 threads, 60 s SHAC runs)
name=$1; sets=$2; shift 2
cd "$(git rev-parse --show-toplevel)"
for s in "$@"; do
  d=/tmp/timed/runs/${name}_s$s
  [ -f $d/eval_hard_static.json ] && continue
  rm -rf $d; mkdir -p /tmp/timed/runs
  args=""
  for kv in $sets; do args="$args --set $kv"; done
  python scripts/train.py --algorithm shac --seed $s --iterations 600 --run-dir $d \
     --set apg.time_limit_s=60 --set policy_selection=best --set apg.critic_lambda=0.95 --set apg.critic_epochs=4 \
     $args --print-every 50 > /tmp/timed/runs/${name}_s$s.log 2>&1
  python3 - "$d" "$name" "$s" <<'PY' >> /tmp/timed/results.txt
import json, sys, re
d, name, s = sys.argv[1:]
m = json.load(open(f"{d}/eval_hard_static.json"))["metrics"]
log = open(f"/tmp/timed/runs/{name}_s{s}.log").read()
t = re.search(r"trained in ([0-9.]+) s \(([0-9]+) iterations, ([0-9,]+) env-steps", log)
r = {k: round(m[k]["mean"], 4) for k in ("reward", "success", "survival", "depth_error")}
lvl = r["success"] >= 0.38 and r["survival"] >= 0.97
print(name, s, t.group(1), t.group(2), t.group(3), r, "LEVEL" if lvl else "")
PY
done
