"""Evaluate a trained policy or a classical visual-servo controller. See --help."""

import sys

from newton_servo.cli.evaluate import entry

if __name__ == "__main__":
    sys.exit(entry())
