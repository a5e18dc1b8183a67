"""Create, show and edit newton-servo USD scenes. See --help."""

import sys

from newton_servo.cli.edit_scene import entry

if __name__ == "__main__":
    sys.exit(entry())
