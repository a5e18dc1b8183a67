"""Tune the classical visual-servo gains (CEM search or gradient descent through the simulation). See --help."""

import sys

from newton_servo.cli_tune import entry

if __name__ == "__main__":
    sys.exit(entry())
