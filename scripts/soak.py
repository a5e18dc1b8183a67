"""Soak the environment with random and extreme actions and injected divergence. See --help."""

import sys

from newton_servo.cli.soak import entry

if __name__ == "__main__":
    sys.exit(entry())
