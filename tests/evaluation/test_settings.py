"""An evaluation recorded before a config group or one of its fields existed was made with its default: it counts as
made with today's settings, and one with another value does not; how a step is launched is not a setting."""

from __future__ import annotations

import json

from newton_servo.config import EnvConfig, to_dict
from newton_servo.evaluation.settings import ADDED_LATER, current_settings, shared_settings


def test_records_missing_added_groups_or_fields_match_todays_settings():
    env = json.loads(json.dumps(to_dict(EnvConfig(device="cpu"))))
    older = {k: v for k, v in env.items() if k not in ADDED_LATER}  # before the realism groups
    assert shared_settings(older) == current_settings("cpu")
    partial = {**env, "randomization": {k: v for k, v in env["randomization"].items() if k != "camera_pitch_deg"}}
    assert shared_settings(partial) == current_settings("cpu")  # before one field of a group
    no_blob = {**env, "perception": {k: v for k, v in env["perception"].items() if k not in ("blob", "depth_gate")}}
    assert shared_settings(no_blob) == current_settings("cpu")  # before the blob rule: every record was `merged`
    assert shared_settings({**env, "perception": {**env["perception"], "blob": "nearest"}}) != current_settings("cpu")
    other = {**env, "timing": {**env["timing"], "cue_latency_steps": 2}}
    assert shared_settings(other) != current_settings("cpu")


def test_how_a_step_is_launched_is_not_a_shared_setting():
    """A record from before the CPU step graph, or one stepped kernel by kernel, met today's environment."""
    env = json.loads(json.dumps(to_dict(EnvConfig(device="cpu"))))
    before = {**env, "sim": {k: v for k, v in env["sim"].items() if k != "cpu_graph"}}
    assert shared_settings(before) == current_settings("cpu")
    assert shared_settings({**env, "sim": {**env["sim"], "cpu_graph": False}}) == current_settings("cpu")
    assert shared_settings({**env, "sim": {**env["sim"], "decimation": 4}}) != current_settings("cpu")
