"""`scripts/replay.py FILE.rrd`: open a recording in the Rerun viewer, or `--summary` it headless."""

from __future__ import annotations

import json

from newton_servo.cli import ArgumentParser, existing_file, run_main
from newton_servo.evaluation.replay import format_summary, open_viewer, summarise_rrd


def main(argv: list[str]) -> int:
    p = ArgumentParser(prog="replay.py", description="Open a recorded episode in Rerun, or summarise it.")
    p.add_argument("file", type=existing_file, help="a .rrd recording")
    p.add_argument("--summary", action="store_true", help="print what the file holds instead of opening a viewer")
    p.add_argument("--json", action="store_true", help="with --summary, print JSON")
    args = p.parse_args(argv)
    if args.summary:
        s = summarise_rrd(args.file)
        print(json.dumps(s, indent=2) if args.json else format_summary(s))
        return 0
    return open_viewer(args.file)


def entry() -> int:
    return run_main(main)
