# Session 2026-12-25c GPU batch 3 (issue 30), on the H100 that came with little device time left: the main job at
# 7ce823e (seeds 0-2), training iterations against 1ad8587's tree (before compute_returns went into the rollout
# graph and the parameters' copy was skipped), the CUDA test of the rollout graph's returns. Usage: bash k.sh <commit>
set -u
export GIT_DIR=/nonexistent NEWTON_SERVO_COMMIT=$1
export PYTHONPATH=/tmp/site:$PWD
python3 -c "import warp, newton" 2>/dev/null || { echo "NOT STAGED"; exit 3; }
mkdir -p $OUT /tmp/runs4
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee $OUT/card.txt
start=$(date +%s)
for s in 0 1 2; do
  [ $(( $(date +%s) - start )) -gt 100 ] && { echo "time up before seed $s"; break; }
  t0=$(date +%s)
  timeout 60 python3 scripts/train.py --device cuda:0 --seed $s --run-dir /tmp/runs4/main_f_s$s > /tmp/runs4/main_f_s$s.log 2>&1
  echo "seed $s rc=$? ($(( $(date +%s) - t0 )) s): $(grep -E 'trained in' /tmp/runs4/main_f_s$s.log | cut -c16-40) $(grep -E '^\| visual' /tmp/runs4/main_f_s$s.log | cut -d'|' -f3,8,9)"
done
tar czf $OUT/main_jobs4.tgz --exclude='events.out*' --exclude='*.pt' --exclude='*.onnx' --exclude='git' -C /tmp runs4
for v in new old; do
  pp=$PWD; [ $v = old ] && pp=$PWD/.gpuwheels/batch/old
  PYTHONPATH=/tmp/site:$pp timeout 50 python3 $pp/scripts/bench.py --train --device cuda:0 --counts 4096 --iterations 20 \
    --fused-losses on --rollout-graph --json $OUT/bench_$v.json > $OUT/bench_$v.log 2>&1
  echo "bench $v rc=$? ($(( $(date +%s) - start )) s): $(grep -E '^\| 4,096' $OUT/bench_$v.log)"
done
left=$(( 275 - ($(date +%s) - start) ))
[ $left -gt 20 ] && timeout $left python3 -m pytest -q -rs -x tests/rl/test_rollout.py -k "cuda or graph" > $OUT/pytest_cuda.txt 2>&1
echo "pytest rc=$? ($(( $(date +%s) - start )) s)"; tail -2 $OUT/pytest_cuda.txt
