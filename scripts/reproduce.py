"""Reproduce the paper's study: every table and the training-curve figure. See --help."""

import sys

from newton_servo.cli.reproduce import entry

if __name__ == "__main__":
    sys.exit(entry())
