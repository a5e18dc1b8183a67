"""Train a servo policy with PPO (rsl-rl) under a curriculum, then evaluate it. See --help."""

import sys

from newton_servo.cli.train import entry

if __name__ == "__main__":
    sys.exit(entry())
