"""Kernels and device time of one eager PPO update (graph_update off) of the main job's recipe at 4,096 environments,
with torch's losses and with the fused ones: what the captured graph replays."""
import sys, tempfile, time
import torch
from torch.profiler import ProfilerActivity, profile
from newton_servo.rl.rollout import Rollout
from newton_servo.rl.train import train
from newton_servo.rl.train_config import make_train_config
from newton_servo.tools.train_bench import _NoLog

for fused in (False, True):
    cfg = make_train_config("cuda:0", 4096, 0, iterations=3, save_interval=10**6,
                            overrides={"ppo.fused_losses": fused, "ppo.cuda_graph_update": False})
    with tempfile.TemporaryDirectory() as d:
        runner = train(cfg, f"{d}/run", quiet=True)
    alg = runner.alg
    rollout = Rollout(runner.env, alg, _NoLog(), 24)
    with torch.inference_mode():
        alg.compute_returns(rollout.collect(runner.env.get_observations()))
    torch.cuda.synchronize()
    with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as prof:
        alg.update()
        torch.cuda.synchronize()
    events = [e for e in prof.events() if e.device_type == torch.autograd.DeviceType.CUDA]
    dev_us = sum(e.device_time for e in events)
    print(f"fused_losses={fused}: {len(events)} device kernels/copies in one update, {dev_us / 1e3:.2f} ms device time",
          flush=True)
    print(prof.key_averages().table(sort_by="self_device_time_total", row_limit=15))
