"""Print the table of the APG runs in this folder (one sub-folder a run: config.json, train.log,
eval_hard_static.json), the paper's level counted with the study's own rule (`newton_servo.study.diffsim`)."""

import json
import pathlib
import re

from newton_servo.study.diffsim import PAPER_SUCCESS, PAPER_SURVIVAL

here = pathlib.Path(__file__).parent
rows, groups = [], {}
for run in sorted(here.glob("*/eval_hard_static.json"), key=lambda p: (p.parent.name.rsplit("_s", 1)[0],
                                                                        int(p.parent.name.rsplit("_s", 1)[1]))):
    name = run.parent.name
    m = json.loads(run.read_text())["metrics"]
    log = (run.parent / "train.log").read_text()
    trained = re.search(r"trained in ([\d.]+) s \((\d+) iterations, ([\d,]+) env-steps\)", log)
    ok = m["success"]["mean"] >= PAPER_SUCCESS and m["survival"]["mean"] >= PAPER_SURVIVAL
    group = name.rsplit("_s", 1)[0]
    groups.setdefault(group, []).append(ok)
    rows.append(f"| {group} | {name.rsplit('_s', 1)[1]} | {trained[1]} | {trained[2]} | {trained[3]} | "
                f"{m['reward']['mean']:.2f} | {m['success']['mean']:.3f} | {m['survival']['mean']:.3f} | "
                f"{'yes' if ok else 'no'} |")
print("| runs | seed | training [s] | windows | env-steps | reward | success | survival | at the level |")
print("|---|---:|---:|---:|---:|---:|---:|---:|---|")
print("\n".join(rows))
print()
for group, oks in groups.items():
    print(f"- {group}: {sum(oks)} of {len(oks)} at the level")
