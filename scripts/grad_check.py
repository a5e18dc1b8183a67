"""Check the tape's gradient against finite differences over several horizons. See --help."""

import sys

from newton_servo.cli.grad_check import entry

if __name__ == "__main__":
    sys.exit(entry())
