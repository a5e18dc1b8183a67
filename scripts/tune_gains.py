"""Tune the classical visual-servo gains (CEM search or gradient descent through the simulation). See --help."""

import sys

from newton_servo.cli.tune_gains import entry

if __name__ == "__main__":
    sys.exit(entry())
