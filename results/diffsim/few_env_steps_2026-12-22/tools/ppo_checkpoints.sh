#!/bin/bash
# usage: ppo_checkpoints.sh SEED...  PPO (the CPU main job's recipe, its 12 M env-step schedule) with checkpoints every
# 4 iterations, stopped after iteration 92; then every checkpoint up to 88 evaluated (eval_protocol.py)
tools=$(cd "$(dirname "$0")" && pwd)
cd "$(git rev-parse --show-toplevel)"
for s in "$@"; do
  d=/tmp/ppofine/runs/ppo_s$s
  if [ ! -f $d/model_88.pt ]; then
    rm -rf $d; mkdir -p /tmp/ppofine/runs
    python scripts/train.py --seed $s --device cpu --save-interval 4 --eval-episodes 0 --run-dir $d \
      --print-every 10 > /tmp/ppofine/runs/ppo_s$s.log 2>&1 &
    pid=$!
    while [ ! -f $d/model_92.pt ] && kill -0 $pid 2>/dev/null; do sleep 2; done
    kill $pid 2>/dev/null; wait $pid 2>/dev/null
  fi
  python "$tools/eval_protocol.py" checkpoints $d 88 >> /tmp/ppofine/results.txt
done
