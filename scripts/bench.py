"""Benchmark environment throughput (physics, rasterised, ray-traced, with the policy). See --help."""

import sys

from newton_servo.cli.bench import entry

if __name__ == "__main__":
    sys.exit(entry())
