"""Choose a training recipe on search seeds, validate it on held-out seeds. See --help."""

import sys

from newton_servo.cli.recipe_search import entry

if __name__ == "__main__":
    sys.exit(entry())
