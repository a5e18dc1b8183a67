#!/bin/bash
# usage: shac_runs.sh NAME NUM_ENVS CONFIG "KEY=VALUE ..." SEED...   (SHAC runs, one at a time, train.py's own evaluation)
#   the fixed-window sweep:  shac_runs.sh n8 8 configs/shac_60s.json "iterations=390 apg.time_limit_s=0" 0 1 2
#   153,600 env-steps:       shac_runs.sh k150 8 configs/shac_150k.json "" 0 1 2 3 4 5 6 7
#   174,080 env-steps:       shac_runs.sh k170 8 configs/shac_170k.json "" 0 1 2 3 4 5 6 7
#   the centre pull:         shac_runs.sh cp1 8 configs/shac_150k.json "apg.center_pull=1" 0 1 2 3 4 5 6 7
name=$1; n=$2; config=$3; sets=$4; shift 4
tools=$(cd "$(dirname "$0")" && pwd)
cd "$(git rev-parse --show-toplevel)"
for s in "$@"; do
  d=/tmp/fewer/runs/${name}_s$s
  [ -f $d/eval_hard_static.json ] && continue
  rm -rf $d; mkdir -p /tmp/fewer/runs
  args=""; for kv in $sets; do args="$args --set $kv"; done
  python scripts/train.py --algorithm shac --config $config --num-envs $n --seed $s $args --run-dir $d \
    --print-every 50 > /tmp/fewer/runs/${name}_s$s.log 2>&1
  python "$tools/result_line.py" $d /tmp/fewer/runs/${name}_s$s.log $name $s >> /tmp/fewer/results.txt
done
