# Session 2026-12-25c GPU batch (issue 30), on the card that came (card.txt): the CUDA tests of the captured update and rollout (the
# shared capture helper), training iterations torch against fused losses with the rollout graph (A B A B), where
# the main job's time outside its iterations goes, and the main job with the fused losses (seeds 0-4) and
# without (0-1). Usage: bash g.sh <commit>
set -u
export PYTHONPATH=/tmp/site:$PWD GIT_DIR=/nonexistent NEWTON_SERVO_COMMIT=$1
python3 -c "import warp, newton" 2>/dev/null || { echo "NOT STAGED"; exit 3; }
mkdir -p $OUT /tmp/runs
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee $OUT/card.txt
start=$(date +%s)
timeout 200 python3 -m pytest -q -rs tests/rl/test_ppo_graph.py tests/rl/test_rollout.py -k "cuda or graph" \
  > $OUT/pytest_cuda.log 2>&1
echo "pytest rc=$? ($(( $(date +%s) - start )) s)"; tail -3 $OUT/pytest_cuda.log
timeout 150 python3 scripts/bench.py --train --device cuda:0 --counts 4096 --iterations 20 --fused-losses both \
  --rollout-graph --repeats 2 --json $OUT/bench_train.json > $OUT/bench_train.log 2>&1
echo "bench rc=$? ($(( $(date +%s) - start )) s)"; grep -E "^\| 4,096" $OUT/bench_train.log
for v in old new old new; do  # A B A B: db91d35 (before the loop's changes) against this commit, seed 5
  pp=$PWD; [ $v = old ] && pp=$PWD/.gpuwheels/batch/old
  n=$(ls -d /tmp/runs/outside_${v}_* 2>/dev/null | wc -l)
  PYTHONPATH=/tmp/site:$pp timeout 60 python3 .gpuwheels/batch/outside_loop.py cuda:0 5 /tmp/runs/outside_${v}_$n \
    > $OUT/outside_loop_${v}_$n.txt 2>&1
  echo "outside $v rc=$? ($(( $(date +%s) - start )) s): $(grep -E '^device' $OUT/outside_loop_${v}_$n.txt)"
done
for job in "f 0" "t 0" "f 1" "f 2" "t 1" "f 3" "f 4"; do
  set -- $job
  [ $(( $(date +%s) - start )) -gt ${MAIN_S:-520} ] && { echo "time up before $job"; break; }
  fl=false; [ $1 = f ] && fl=true
  t0=$(date +%s)
  timeout 75 python3 scripts/train.py --device cuda:0 --seed $2 --set ppo.fused_losses=$fl \
    --run-dir /tmp/runs/main_${1}_s$2 > /tmp/runs/main_${1}_s$2.log 2>&1
  echo "fused=$fl seed $2 rc=$? ($(( $(date +%s) - t0 )) s): $(grep -E 'trained in' /tmp/runs/main_${1}_s$2.log | cut -c16-40) $(grep -E '^\| visual' /tmp/runs/main_${1}_s$2.log | cut -d'|' -f3,8,9)"
done
tar czf $OUT/main_jobs.tgz --exclude='events.out*' --exclude='*.pt' --exclude='*.onnx' --exclude='git' -C /tmp runs
echo "total $(( $(date +%s) - start )) s"
