"""Print each group of runs in this folder: how many reach the level (success >= 0.38, survival >= 97 %) on the
standard evaluation, and each seed's success / survival (* = short of the level)."""
import json, pathlib, re, sys, collections
root = pathlib.Path(__file__).parent
groups = collections.defaultdict(list)
for e in sorted(root.glob("*/eval_hard_static.json")):
    g, s = e.parent.name.rsplit("_s", 1)
    m = json.loads(e.read_text())["metrics"]
    ok = m["success"]["mean"] >= 0.38 and m["survival"]["mean"] >= 0.97
    groups[g].append((int(s), round(m["success"]["mean"], 3), round(m["survival"]["mean"], 3), ok))
for g, rows in groups.items():
    rows.sort()
    print(g, f"{sum(r[3] for r in rows)} of {len(rows)}", " ".join(f"s{r[0]}:{r[1]}/{r[2]}{'' if r[3] else '*'}" for r in rows))
