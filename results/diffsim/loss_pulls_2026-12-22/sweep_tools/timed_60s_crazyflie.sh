#!/bin/bash
cd "$(git rev-parse --show-toplevel)"
for s in "$@"; do
  d=/tmp/timed/cf/cf_s$s; rm -rf $d; mkdir -p /tmp/timed/cf
  python scripts/train.py --algorithm shac --realism crazyflie --config configs/shac_60s.json --seed $s --run-dir $d --print-every 50 > /tmp/timed/cf/cf_s$s.log 2>&1
  python3 - "$d" "$s" <<'PY' >> /tmp/timed/cf_results.txt
import json, sys, re
d, s = sys.argv[1:]
m = json.load(open(f"{d}/eval_hard_static.json"))["metrics"]
log = open(f"{d}.log").read()
t = re.search(r"trained in ([0-9.]+) s \(([0-9]+) iterations, ([0-9,]+) env-steps", log)
r = {k: round(m[k]["mean"], 4) for k in ("reward", "success", "survival", "depth_error", "center_error")}
print("crazyflie", s, t.group(1), t.group(2), t.group(3), r, "LEVEL" if r["success"] >= 0.38 and r["survival"] >= 0.97 else "")
PY
done
