"""Open a recorded episode in the Rerun viewer, or print what it holds (--summary). See --help."""

import sys

from newton_servo.cli.replay import entry

if __name__ == "__main__":
    sys.exit(entry())
