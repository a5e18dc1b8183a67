"""The re-acquisition study (issue 27): memory, recurrent and pixel policies against classical controllers with
search under target loss. See --help."""

import sys

from newton_servo.cli.reacquisition_study import entry

if __name__ == "__main__":
    sys.exit(entry())
