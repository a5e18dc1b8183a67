"""Reading a recorded episode back, headless (Rerun's own `rerun.chunk.RrdReader`), or opening it in the viewer."""

from __future__ import annotations

import json
import pathlib
import shutil
import subprocess
import sys

from newton_servo.runio import RunError


def summarise_rrd(path) -> dict:
    """What a recording holds, read back with Rerun's own reader (`rerun.chunk.RrdReader`)."""
    import rerun.chunk as rc  # noqa: PLC0415 (defers rerun: argument errors come first)

    try:
        reader = rc.RrdReader(str(path))
        chunks = list(reader.stream())
    except Exception as exc:  # Rerun raises its own error types for foreign files
        raise RunError(f"{path} is not a readable Rerun recording ({type(exc).__name__}: {exc})") from None
    entities: dict[str, int] = {}
    steps: set[int] = set()
    sim_time = 0.0
    summary = None
    for ch in chunks:
        path_ = str(ch.entity_path)
        if path_.startswith("/__"):
            continue
        entities[path_] = entities.get(path_, 0) + ch.num_rows
        batch = ch.to_record_batch()
        names = batch.schema.names
        if "step" in names:
            steps.update(v for v in batch.column("step").to_pylist() if v is not None)
        if "sim_time" in names:
            vals = [v for v in batch.column("sim_time").to_pylist() if v is not None]
            if vals:
                last = max(vals)
                sim_time = max(sim_time, last.total_seconds() if hasattr(last, "total_seconds") else float(last) * 1e-9)
        if path_ == "/episode/summary" and "TextDocument:text" in names:
            summary = json.loads(batch.column("TextDocument:text").to_pylist()[-1][0])
    return {
        "file": str(path),
        "entities": dict(sorted(entities.items())),
        "steps": max(steps) if steps else 0,  # policy steps taken; step 0 is the initial state
        "frames": len(steps),
        "duration_s": round(sim_time, 4),
        "final_metrics": summary,
    }


def format_summary(s: dict) -> str:
    lines = [f"{s['file']}: {s['steps']} policy steps ({s['frames']} frames), {s['duration_s']:.2f} s simulated",
             "entities (rows):"]
    lines += [f"  {name}  ({rows})" for name, rows in s["entities"].items()]
    if s["final_metrics"]:
        lines.append("final metrics:")
        lines += [f"  {k}: {v:.4g}" if isinstance(v, float) else f"  {k}: {v}" for k, v in s["final_metrics"].items()]
    return "\n".join(lines)


def open_viewer(path) -> int:
    """Open a recording in the Rerun viewer (after checking that it is one); the viewer's exit status."""
    summarise_rrd(path)  # refuse a file that is not a recording before starting a viewer
    viewer = shutil.which("rerun") or str(pathlib.Path(sys.executable).parent / "rerun")
    return subprocess.call([viewer, str(path)])
