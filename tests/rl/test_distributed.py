"""torchrun with two CPU ranks (gloo): per-rank seeds, rank 0 alone writes, parameters agree after updates, the
budget shared by the ranks."""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys

import torch


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_ranks_on_gloo(tmp_path, repo_root):
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", f"--master_port={free_port()}",
           "scripts/train.py", "--device", "cpu", "--num-envs", "16", "--budget", "768", "--save-interval", "1",
           "--set", "ppo.num_steps_per_env=8", "--run-dir", str(run), "--eval-episodes", "0", "--print-every", "1"]
    r = subprocess.run(cmd, cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    ranks = dict(re.findall(r"rank (\d)/2: env seed \d+, actor parameters sha256 ([0-9a-f]+)", r.stdout))
    seeds = dict(re.findall(r"rank (\d)/2: env seed (\d+)", r.stdout))
    assert set(ranks) == {"0", "1"}
    assert ranks["0"] == ranks["1"]  # the averaged updates keep the ranks' policies identical
    assert seeds == {"0": "0", "1": "1000"}  # each rank draws its own episodes
    # rank 0 alone reports (searched anywhere in a line: the two ranks share one stdout; in one CI run under load only
    # 2 of the 3 reports began a line, and its output was not kept: it is printed on a failure now)
    assert len(re.findall(r"it +\d+/3 \|", r.stdout)) == 3, r.stdout[-3000:]
    assert len(list(run.glob("events.out.tfevents.*"))) == 1
    assert (run / "curves.csv").read_text().count("\n") == 4  # header + 3 iterations, written once
    ckpt = torch.load(run / "model_3.pt", weights_only=True)
    meta = ckpt["infos"]["newton_servo"]
    assert meta["world_size"] == 2 and meta["rank_seeds"] == [0, 1000]
    # 768 env-steps over 2 ranks of 16 envs x 8 steps: 3 iterations each (not 6 each), recorded as trained
    budget = {"world_size": 2, "num_envs_per_rank": 16, "iterations_per_rank": 3, "env_steps_total": 768}
    assert {k: meta[k] for k in budget} == budget
    assert {k: json.loads((run / "config.json").read_text())[k] for k in budget} == budget
    assert (run / "curves.csv").read_text().splitlines()[-1].split(",")[1] == "768"  # env_steps of every rank
