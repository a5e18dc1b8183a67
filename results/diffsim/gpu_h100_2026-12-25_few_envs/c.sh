# Session 2026-12-25 GPU batch 2 (issue 29): APG in 5 s with fewer environments (env-steps against PPO's), then
# PPO's env-steps to the level at a fine checkpoint spacing. Usage: bash c.sh <commit>
set -u
export PYTHONPATH=/tmp/site:$PWD GIT_DIR=/nonexistent NEWTON_SERVO_COMMIT=$1
python3 -c "import warp, newton" 2>/dev/null || { echo "NOT STAGED"; exit 3; }
mkdir -p $OUT /tmp/runs
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee $OUT/card.txt
start=$(date +%s)
for n in ${ENVS:-128 512}; do for s in 0 1 2 3 4; do
  [ $(( $(date +%s) - start )) -gt ${APG_S:-250} ] && { echo "APG time up before n=$n s=$s"; break 2; }
  t0=$(date +%s)
  timeout 200 python3 scripts/train.py --algorithm apg --config configs/apg_5s_gpu.json --num-envs $n --seed $s \
    --device cuda:0 --run-dir /tmp/runs/apg5_n${n}_s$s --eval-runs 5 --eval-episodes 200 > /tmp/runs/apg5_n${n}_s$s.log 2>&1
  echo "n=$n seed $s rc=$? ($(( $(date +%s) - t0 )) s): $(grep -E 'trained in' /tmp/runs/apg5_n${n}_s$s.log | cut -c16-80)"
  grep -E "^\| APG" /tmp/runs/apg5_n${n}_s$s.log | cut -d'|' -f3,7,8,9
done; done
tar czf $OUT/apg5_small.tgz --exclude='events.out*' --exclude='model_[0-9]*.pt' -C /tmp runs
left=$(( ${BUDGET_S:-560} - ($(date +%s) - start) ))
echo "PPO: ${left} s left"
timeout $(( left > 30 ? left - 20 : 10 )) python3 scripts/diffsim_study.py --methods ppo --seeds 0 1 2 3 4 \
  --ppo-budget 40000000 --checkpoints 40 --device cuda:0 --out /tmp/ppo_fine > /tmp/ppo_fine.log 2>&1
echo "ppo rc=$?"; tail -4 /tmp/ppo_fine.log; cp /tmp/ppo_fine.log $OUT/
tar czf $OUT/ppo_fine.tgz --exclude='events.out*' --exclude='*.pt' --exclude='*.onnx' -C /tmp ppo_fine
du -sh $OUT/*
