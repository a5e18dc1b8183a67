"""The verdicts of a study against an earlier one's: which of the paper's claims changed, and why.

A study folder may hold `verdict_changes.json`, written by a person once the study is done:

    {"previous": "study_2026-12-15/REPORT.md",        (the earlier report, relative to the study folder)
     "why": {"<claim of the earlier report>": "what changed it", ...}}

The report then lists every claim whose verdict differs from the earlier report's claims table, with its note
(claims are matched by position: both reports check the paper's claims in the same order).
"""

from __future__ import annotations

import json
import pathlib

from newton_servo.runio import RunError
from newton_servo.study.stats import md_table

CHANGES_FILE = "verdict_changes.json"
CLAIMS_HEADING = "## The paper's claims, checked in our runs"


def read_verdicts(report: pathlib.Path) -> list[tuple[str, str]]:
    """(claim, verdict) of each row of a REPORT.md's claims table."""
    try:
        lines = report.read_text().splitlines()
        start = lines.index(CLAIMS_HEADING)
    except (OSError, ValueError):
        raise RunError(f"{report} is not a study report with a claims table") from None
    rows = []
    for line in lines[start + 4:]:  # after the heading, a blank line, the header and its rule
        if not line.startswith("| "):
            break
        cells = [c.strip().replace("\\|", "|") for c in line.strip().strip("|").split(" | ")]
        rows.append((cells[0], cells[1]))
    return rows


def changed_verdicts(out, verdicts) -> tuple[str, list[list[str]]] | None:
    """(the earlier report's path, rows of claim, before, now, why) for the claims whose verdict changed; None where
    the study folder has no `verdict_changes.json`."""
    path = pathlib.Path(out) / CHANGES_FILE
    if not path.is_file():
        return None
    try:
        spec = json.loads(path.read_text())
        previous, why = spec["previous"], spec.get("why", {})
    except (json.JSONDecodeError, KeyError, TypeError):
        raise RunError(f"{path} must be JSON with 'previous' (a REPORT.md) and 'why' (claim -> note)") from None
    before = read_verdicts(pathlib.Path(out) / previous)
    if len(before) != len(verdicts):
        raise RunError(f"{previous} checks {len(before)} claims, this study {len(verdicts)}: they cannot be matched")
    rows = [[claim, old, new, why.get(old_claim, "(no note)")]
            for (old_claim, old), (claim, new, _) in zip(before, verdicts) if old != new]
    return previous, rows


def changes_section(out, verdicts) -> list[str]:
    """The report's lines on the verdicts that changed against the earlier study (none without the file)."""
    found = changed_verdicts(out, verdicts)
    if found is None:
        return []
    previous, rows = found
    head = [f"## Verdicts against the earlier study (`{previous}`)", ""]
    if not rows:
        return head + ["Every verdict is the same as the earlier study's.", ""]
    return head + [f"{len(rows)} of {len(verdicts)} verdicts changed:", "",
                   md_table(["claim", "before", "now", "why"], rows), ""]
