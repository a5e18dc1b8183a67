"""APG, SHAC and PPO over seeds, each run's checkpoints evaluated against wall-clock and env-steps. See --help."""

import sys

from newton_servo.cli.diffsim_study import entry

if __name__ == "__main__":
    sys.exit(entry())
