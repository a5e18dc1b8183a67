import json, sys
from newton_servo.tools.train_bench import measure_training
rows=[]
for rep in range(2):
    for fused in (False, True):
        r = measure_training("cpu", 1024, iterations=8, warmup=2, overrides={"ppo.fused_losses": fused})
        r["fused"]=fused; rows.append(r)
        print(fused, f"iter {r['iteration_ms']:.1f} collect {r['collect_ms']:.1f} update {r['update_ms']:.1f} train {r['train_env_steps_per_s']:,.0f}", flush=True)
json.dump(rows, open("/tmp/ab_cpu.json","w"), indent=1)
