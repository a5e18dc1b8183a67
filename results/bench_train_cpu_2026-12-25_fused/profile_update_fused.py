import tempfile, time, torch
from torch.profiler import ProfilerActivity, profile
from newton_servo.rl.rollout import Rollout
from newton_servo.rl.train import train
from newton_servo.rl.train_config import make_train_config
from newton_servo.tools.train_bench import _NoLog
cfg = make_train_config("cpu", 1024, 0, iterations=3, save_interval=10**6, overrides={"ppo.fused_losses": True})
with tempfile.TemporaryDirectory() as d:
    runner = train(cfg, f"{d}/run", quiet=True)
alg = runner.alg
rollout = Rollout(runner.env, alg, _NoLog(), 24)
with torch.inference_mode():
    alg.compute_returns(rollout.collect(runner.env.get_observations()))
with profile(activities=[ProfilerActivity.CPU]) as prof:
    t0=time.perf_counter(); alg.update(); print("wall", time.perf_counter()-t0)
print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=22))
