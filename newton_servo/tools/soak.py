"""Soak run: millions of environment steps under random and extreme actions, with divergence injected.

A quarter of the environments act at random, a quarter saturate at a random corner of [-1, 1]^4 drawn
anew each step, a quarter hold one saturated corner for the whole run (full moments spin the body up
until its explicit integration diverges) and a quarter get non-finite actions (NaN, +-inf); every
`inject_every` steps one environment's drone state is set to NaN or inf. The run reports the resets by cause and
checks, every step, that no non-finite value reached the observations or the rewards.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from newton_servo.config import EnvConfig
from newton_servo.kernels.records import FIELD
from newton_servo.sim.env import ServoEnv


def soak(env_steps: int, num_envs: int, device: str = "cpu", seed: int = 0, inject_every: int = 50,
         progress=print) -> dict:
    env = ServoEnv(EnvConfig(num_envs=num_envs, device=device, seed=seed))
    gen = torch.Generator(device=device).manual_seed(seed)
    q4 = num_envs // 4
    held = torch.sign(torch.rand(q4, 4, generator=gen, device=device) * 2 - 1)
    bad_values = torch.tensor([float("nan"), float("inf"), -float("inf")], device=device)
    steps = max(1, env_steps // num_envs)
    resets = {"died": 0, "time_out": 0, "diverged": 0}
    injected, bad_outputs = 0, 0
    bpw, drone = env.servo.bodies_per_world, env.servo.drone_body
    t0 = time.time()
    for k in range(steps):
        a = torch.rand(num_envs, 4, generator=gen, device=device) * 2 - 1
        a[q4 : 2 * q4] = torch.sign(a[q4 : 2 * q4])
        a[2 * q4 : 3 * q4] = held
        idx = torch.randint(0, 3, (num_envs - 3 * q4, 4), generator=gen, device=device)
        a[3 * q4 :] = bad_values[idx]
        if inject_every and k % inject_every == 0:
            e = int(torch.randint(0, num_envs, (1,), generator=gen, device=device))
            q = env.states[0].body_q.numpy()
            q[e * bpw + drone, k % 7] = np.nan if k % 2 else np.inf
            env.states[0].body_q.assign(q)
            injected += 1
        obs, rew, done, extras = env.step(a)
        finite = bool(torch.isfinite(obs["policy"]).all() and torch.isfinite(obs["critic"]).all()
                      and torch.isfinite(rew).all())
        bad_outputs += 0 if finite else 1
        if done.any():
            rec = env.ep_last.numpy()[done.cpu().numpy() > 0.5]
            diverged = rec[:, FIELD["diverged"]] > 0.5
            time_out = rec[:, FIELD["time_out"]] > 0.5
            resets["diverged"] += int(diverged.sum())
            resets["time_out"] += int(time_out.sum())
            resets["died"] += int((~diverged & ~time_out).sum())
        if progress and (k + 1) % max(1, steps // 10) == 0:
            progress(f"  {(k + 1) * num_envs:>12,} env-steps: resets {resets}, injected {injected}, "
                     f"non-finite outputs {bad_outputs} [{time.time() - t0:.0f} s]")
    wall = time.time() - t0
    state_finite = bool(np.isfinite(env.states[0].body_q.numpy()).all())
    return {"env_steps": steps * num_envs, "num_envs": num_envs, "device": device, "resets": resets,
            "injected_divergences": injected, "steps_with_nonfinite_outputs": bad_outputs,
            "final_state_finite": state_finite, "wall_s": wall, "env_steps_per_s": steps * num_envs / wall}
