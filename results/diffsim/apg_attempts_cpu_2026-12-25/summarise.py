"""Print the table of the validated-attempt APG runs in this folder (one sub-folder a run: config.json,
attempts.json, eval_hard_static.json, train.log), the paper's level counted with the study's own rule
(`newton_servo.study.diffsim`) on the standard evaluation (5 runs x 200 episodes, not the validation's episodes)."""

import json
import pathlib
import re

from newton_servo.study.diffsim import PAPER_SUCCESS, PAPER_SURVIVAL

here = pathlib.Path(__file__).parent
rows, groups = [], {}
for run in sorted(here.glob("*/eval_hard_static.json"), key=lambda p: (p.parent.name.rsplit("_s", 1)[0],
                                                                        int(p.parent.name.rsplit("_s", 1)[1]))):
    name = run.parent.name
    group, seed = name.rsplit("_s", 1)
    m = json.loads(run.read_text())["metrics"]
    record = json.loads((run.parent / "attempts.json").read_text())
    log = (run.parent / "train.log").read_text()
    wall = float(re.search(r"trained in ([\d.]+) s \(", log)[1])
    attempts = record["attempts"]
    train_steps = sum(a["env_steps"] for a in attempts)
    val_steps = sum(a["validation"]["env_steps"] for a in attempts)
    ok = m["success"]["mean"] >= PAPER_SUCCESS and m["survival"]["mean"] >= PAPER_SURVIVAL
    groups.setdefault(group, []).append((ok, wall, len(attempts), train_steps + val_steps))
    rows.append(f"| {group} | {seed} | {len(attempts)} | {record['chosen']} | {wall:.1f} | {train_steps:,} | "
                f"{val_steps:,} | {m['reward']['mean']:.2f} | {m['success']['mean']:.3f} | "
                f"{m['survival']['mean']:.3f} | {'yes' if ok else 'no'} |")
print("| runs | seed | attempts | chosen | training [s] | env-steps (training) | env-steps (validation) | reward | "
      "success | survival | at the level |")
print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
print("\n".join(rows))
print()
for group, runs in groups.items():
    walls = sorted(w for _, w, _, _ in runs)
    print(f"- {group}: {sum(ok for ok, *_ in runs)} of {len(runs)} at the level; training {walls[0]:.1f}-{walls[-1]:.1f} s "
          f"(median {walls[len(walls) // 2]:.1f}); {sum(n for _, _, n, _ in runs) / len(runs):.2f} attempts a run; "
          f"env-steps in all {min(s for *_, s in runs):,}-{max(s for *_, s in runs):,}")
