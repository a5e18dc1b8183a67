# Session 2026-12-25c GPU batch 2 (issue 30): the CUDA tests of the captured update and rollout, then the main job
# with (seeds 1-4) and without (0-1) the fused losses. Usage: bash h.sh <commit>
set -u
export PYTHONPATH=/tmp/site:$PWD GIT_DIR=/nonexistent NEWTON_SERVO_COMMIT=$1
python3 -c "import warp, newton" 2>/dev/null || { echo "NOT STAGED"; exit 3; }
mkdir -p $OUT /tmp/runs2
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee $OUT/card.txt
start=$(date +%s)
for job in "t 0" "f 1" "t 1" "f 2" "f 3" "f 4"; do
  set -- $job
  [ $(( $(date +%s) - start )) -gt ${MAIN_S:-300} ] && { echo "time up before $job"; break; }
  fl=false; [ $1 = f ] && fl=true
  t0=$(date +%s)
  timeout 75 python3 scripts/train.py --device cuda:0 --seed $2 --set ppo.fused_losses=$fl \
    --run-dir /tmp/runs2/main_${1}_s$2 > /tmp/runs2/main_${1}_s$2.log 2>&1
  echo "fused=$fl seed $2 rc=$? ($(( $(date +%s) - t0 )) s): $(grep -E 'trained in' /tmp/runs2/main_${1}_s$2.log | cut -c16-40) $(grep -E '^\| visual' /tmp/runs2/main_${1}_s$2.log | cut -d'|' -f3,8,9)"
done
tar czf $OUT/main_jobs2.tgz --exclude='events.out*' --exclude='*.pt' --exclude='*.onnx' --exclude='git' -C /tmp runs2
left=$(( ${TOTAL_S:-540} - ($(date +%s) - start) ))
timeout $left python3 -m pytest -q -rs -x tests/rl/test_ppo_graph.py tests/rl/test_rollout.py -k "cuda or graph" \
  > $OUT/pytest_cuda.txt 2>&1
echo "pytest rc=$? ($(( $(date +%s) - start )) s)"; tail -4 $OUT/pytest_cuda.txt
echo "total $(( $(date +%s) - start )) s"
