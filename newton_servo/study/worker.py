"""One training run of a study in a process of its own: `python -m newton_servo.study.worker RUN_DIR [--resume]`,
with the run's TrainConfig as JSON on standard input (`newton_servo.config.to_dict` of it).

The study starts one worker per run when it trains several at once. SIGTERM makes the run finish its iteration,
save and stop; the exit status is then 75 (work left), 0 once the run is trained to its total.
"""

from __future__ import annotations

import argparse
import json
import sys

from newton_servo.config import from_dict
from newton_servo.rl.train import train_job
from newton_servo.rl.train_config import TrainConfig
from newton_servo.runio import EXIT_PARTIAL


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m newton_servo.study.worker")
    p.add_argument("run_dir")
    p.add_argument("--resume", action="store_true", help="continue the run from its last checkpoint")
    args = p.parse_args(argv)
    cfg = from_dict(TrainConfig, json.loads(sys.stdin.read()))
    return 0 if train_job(cfg, args.run_dir, resume=args.resume, print_every=25).finished else EXIT_PARTIAL


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
