# Session 2026-12-25b GPU batch 2 (issue 30): the main job with the fused losses, then training iterations with the
# rollout graph, torch's losses against the fused ones. Usage: bash f.sh <commit>
set -u
export PYTHONPATH=/tmp/site:$PWD GIT_DIR=/nonexistent NEWTON_SERVO_COMMIT=$1
python3 -c "import warp, newton" 2>/dev/null || { echo "NOT STAGED"; exit 3; }
mkdir -p $OUT /tmp/runs
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee $OUT/card.txt
start=$(date +%s)
for job in "f 0" "t 0" "f 1" "f 2" "t 1" "f 3" "f 4"; do
  set -- $job
  [ $(( $(date +%s) - start )) -gt ${MAIN_S:-230} ] && { echo "time up before $job"; break; }
  fl=false; [ $1 = f ] && fl=true
  t0=$(date +%s)
  timeout 80 python3 scripts/train.py --device cuda:0 --seed $2 --set ppo.fused_losses=$fl \
    --run-dir /tmp/runs/main_${1}_s$2 > /tmp/runs/main_${1}_s$2.log 2>&1
  echo "fused=$fl seed $2 rc=$? ($(( $(date +%s) - t0 )) s): $(grep -E 'trained in' /tmp/runs/main_${1}_s$2.log | cut -c16-40) $(grep -E '^\| visual' /tmp/runs/main_${1}_s$2.log | cut -d'|' -f3,8,9)"
done
tar czf $OUT/main_jobs.tgz --exclude='events.out*' --exclude='*.pt' --exclude='*.onnx' --exclude='git' -C /tmp runs
left=$(( ${TOTAL_S:-400} - ($(date +%s) - start) ))
[ $left -gt 60 ] && timeout $left python3 scripts/bench.py --train --device cuda:0 --counts 4096 --iterations 20 \
  --fused-losses both --rollout-graph --seconds 1 --json $OUT/bench_train_fused_graph.json > $OUT/bench_train_fused_graph.log 2>&1
echo "bench rc=$?"; grep -E "^\| 4,096" $OUT/bench_train_fused_graph.log
echo "total $(( $(date +%s) - start )) s"
