# Session 2026-12-25b GPU batch (issue 30): the fused PPO losses on the card: CUDA tests, training iterations
# A B A B at 4,096 environments, the update's kernels, the main job with them (seeds 0-4) and without (0-1).
set -u
export PYTHONPATH=/tmp/site:$PWD GIT_DIR=/nonexistent NEWTON_SERVO_COMMIT=$1
python3 -c "import warp, newton" 2>/dev/null || { echo "NOT STAGED"; exit 3; }
mkdir -p $OUT /tmp/runs
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee $OUT/card.txt
start=$(date +%s)
timeout 150 python3 -m pytest -q -rs -k "cuda" tests/rl/test_ppo_graph.py > $OUT/pytest_cuda.log 2>&1
echo "pytest rc=$? ($(( $(date +%s) - start )) s)"; tail -3 $OUT/pytest_cuda.log
timeout 200 python3 scripts/bench.py --train --device cuda:0 --counts 4096 --iterations 20 --fused-losses both \
  --repeats 2 --json $OUT/bench_train_fused.json > $OUT/bench_train_fused.log 2>&1
echo "bench rc=$? ($(( $(date +%s) - start )) s)"; grep -E "^\| 4,096" $OUT/bench_train_fused.log
timeout 80 python3 .gpuwheels/batch/prof_upd.py > $OUT/upd_kernels.txt 2>&1
echo "prof rc=$?"; grep "fused_losses=" $OUT/upd_kernels.txt
for job in "f 0" "f 1" "t 0" "f 2" "f 3" "t 1" "f 4"; do
  set -- $job
  [ $(( $(date +%s) - start )) -gt ${MAIN_S:-540} ] && { echo "time up before $job"; break; }
  fl=false; [ $1 = f ] && fl=true
  timeout 90 python3 scripts/train.py --device cuda:0 --seed $2 --set ppo.fused_losses=$fl \
    --run-dir /tmp/runs/main_${1}_s$2 > /tmp/runs/main_${1}_s$2.log 2>&1
  echo "fused=$fl seed $2 rc=$?: $(grep -E 'trained in' /tmp/runs/main_${1}_s$2.log | cut -c16-40) $(grep -E '^\| visual' /tmp/runs/main_${1}_s$2.log | cut -d'|' -f3,8,9)"
done
tar czf $OUT/main_jobs.tgz --exclude='events.out*' --exclude='*.pt' --exclude='*.onnx' --exclude='git' -C /tmp runs
echo "total $(( $(date +%s) - start )) s"
