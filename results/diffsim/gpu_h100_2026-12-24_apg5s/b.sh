# Session 2026-12-25 GPU batch: APG 5 s seeds (issue 29), then the re-acquisition study at 5 seeds (issue 27),
# resumable in /tmp/reacq_gpu across calls on a warm machine. Usage: bash b.sh <commit> ; env SEEDS, BUDGET_S
set -u
export PYTHONPATH=/tmp/site:$PWD GIT_DIR=/nonexistent NEWTON_SERVO_COMMIT=$1
python3 -c "import warp, newton" 2>/dev/null || { echo "NOT STAGED"; exit 3; }
mkdir -p $OUT /tmp/runs
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee $OUT/card.txt
start=$(date +%s)
for s in ${SEEDS:-}; do
  t0=$(date +%s)
  timeout 240 python3 scripts/train.py --algorithm apg --config configs/apg_5s_gpu.json --num-envs 8192 --seed $s \
    --device cuda:0 --run-dir /tmp/runs/apg5_n8192_s$s --eval-runs 5 --eval-episodes 200 > /tmp/runs/apg5_s$s.log 2>&1
  echo "seed $s rc=$? ($(( $(date +%s) - t0 )) s): $(grep -E 'trained in|compiled' /tmp/runs/apg5_s$s.log | cut -c1-110 | tr '\n' ' ')"
  grep -E "^\| APG" /tmp/runs/apg5_s$s.log
  tar czf $OUT/apg5.tgz --exclude='events.out*' -C /tmp runs
done
left=$(( ${BUDGET_S:-560} - ($(date +%s) - start) ))
echo "reacquisition study: ${left} s left"
if [ $left -gt 60 ]; then
  python3 scripts/reacquisition_study.py --out /tmp/reacq_gpu --seeds 5 --cnn-budget 4000000 --cnn-num-envs 1024 \
    --device cuda:0 --jobs 8 --stop-after $(( left - 50 )) > /tmp/reacq_gpu.log 2>&1
  echo "study rc=$?"
  cp /tmp/reacq_gpu.log $OUT/
  tail -5 /tmp/reacq_gpu.log
  ls /tmp/reacq_gpu/evals 2>/dev/null | wc -l
  tar czf $OUT/reacq_gpu.tgz --exclude='events.out*' --exclude='*.pt' --exclude='*.onnx' -C /tmp reacq_gpu
  du -sh $OUT/*
fi
