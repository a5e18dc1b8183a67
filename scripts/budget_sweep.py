"""Direct PPO against its training budget: the smallest budget that converges (SPEC 5). See --help."""

import sys

from newton_servo.cli.budget_sweep import entry

if __name__ == "__main__":
    sys.exit(entry())
