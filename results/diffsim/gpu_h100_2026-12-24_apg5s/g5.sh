# APG in 5 s of training on the card, seeds in turn until the time is up; each run's eval and log under $OUT.
set -u
export PYTHONPATH=/tmp/site:$PWD GIT_DIR=/nonexistent NEWTON_SERVO_COMMIT=$1
python3 -c "import warp, newton" 2>/dev/null || { echo "NOT STAGED"; exit 3; }
mkdir -p $OUT /tmp/runs
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee $OUT/card.txt
start=$(date +%s)
for s in ${SEEDS:-0 1 2 3 4}; do
  if [ $(( $(date +%s) - start )) -gt ${LIMIT:-200} ]; then echo "time up before seed $s"; break; fi
  t0=$(date +%s)
  timeout 90 python3 scripts/train.py --algorithm apg --config configs/apg_5s_gpu.json --num-envs ${ENVS:-8192} --seed $s \
    --device cuda:0 --run-dir /tmp/runs/apg5_n${ENVS:-8192}_s$s --eval-runs 5 --eval-episodes 200 > /tmp/runs/apg5_s$s.log 2>&1
  echo "seed $s rc=$? ($(( $(date +%s) - t0 )) s): $(grep -E 'trained in' /tmp/runs/apg5_s$s.log | tail -1 | cut -c1-90)"
  grep -E "^\| APG" /tmp/runs/apg5_s$s.log
  tar czf $OUT/apg5.tgz --exclude='events.out*' -C /tmp runs
done
