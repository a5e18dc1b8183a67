"""The report lists the verdicts that changed against an earlier study's report, with a person's note on each."""

from __future__ import annotations

import json

import pytest

from newton_servo.runio import RunError
from newton_servo.study.compare import CLAIMS_HEADING, changes_section, read_verdicts

EARLIER = "\n".join(["# Reproduction", "", CLAIMS_HEADING, "", "| claim | verdict | numbers |", "|---|---|---|",
                     "| Curricula comparable | holds | p = 0.3 |", "| Depth \\| not needed | holds | x |",
                     "| Classical is best | contradicted | y |", "", "## Per-seed"])


def test_read_verdicts_parses_the_claims_table(tmp_path):
    (tmp_path / "R.md").write_text(EARLIER)
    assert read_verdicts(tmp_path / "R.md") == [("Curricula comparable", "holds"), ("Depth | not needed", "holds"),
                                                ("Classical is best", "contradicted")]


def test_only_changed_verdicts_are_listed_with_their_note(tmp_path):
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "REPORT.md").write_text(EARLIER)
    (tmp_path / "verdict_changes.json").write_text(json.dumps(
        {"previous": "old/REPORT.md", "why": {"Curricula comparable": "now an equivalence test"}}))
    now = [("Curricula comparable (TOST)", "not shown", "e"), ("Depth | not needed", "holds", "e"),
           ("Classical is best", "holds", "e")]
    text = "\n".join(changes_section(tmp_path, now))
    assert "2 of 3 verdicts changed" in text
    assert "| Curricula comparable (TOST) | holds | not shown | now an equivalence test |" in text
    assert "| Classical is best | contradicted | holds | (no note) |" in text
    assert "Depth" not in text


def test_no_file_no_section_and_a_mismatch_is_refused(tmp_path):
    assert changes_section(tmp_path, [("a", "holds", "")]) == []
    (tmp_path / "REPORT.md").write_text(EARLIER)
    (tmp_path / "verdict_changes.json").write_text(json.dumps({"previous": "REPORT.md"}))
    with pytest.raises(RunError):
        changes_section(tmp_path, [("a", "holds", "")])
