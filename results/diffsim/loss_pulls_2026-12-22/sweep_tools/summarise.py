import json, pathlib, collections
root = pathlib.Path("/tmp/sweep/runs")
LABEL = {
 "base": "TD(0.95), 4 critic epochs, best (the 60 s variant of before)",
 "n10": "+ env.conditions.action_noise_std=0.1 (noise in the action processing)",
 "n20": "+ env.conditions.action_noise_std=0.2",
 "e10": "+ apg.exploration_std=0.1", "e20": "+ apg.exploration_std=0.2", "e30": "+ apg.exploration_std=0.3",
 "cur": "+ apg.curriculum (Visual)",
 "lr10": "+ apg.final_lr_fraction=0.1",
 "dp05": "+ apg.depth_pull=0.5", "dp10": "+ apg.depth_pull=1", "dp20": "+ apg.depth_pull=2", "dp30": "+ apg.depth_pull=3",
 "dp10cw": "+ depth_pull=1, crash_weight=0.05", "dp20cw": "+ depth_pull=2, crash_weight=0.05",
 "dp30cw05": "+ depth_pull=3, crash_weight=0.05", "dp30cw20": "+ depth_pull=3, crash_weight=0.2",
 "dp10cur": "+ depth_pull=1, curriculum", "dp20cur": "+ depth_pull=2, curriculum",
 "dp10e10": "+ depth_pull=1, exploration_std=0.1",
 "dp20hp50": "+ depth_pull=2, height_pull=50", "dp20hp200": "+ depth_pull=2, **height_pull=200**",
 "dp20cwhp50": "+ depth_pull=2, height_pull=50, crash_weight=0.05",
 "dp30hp200": "+ depth_pull=3, height_pull=200 (on three seeds that depth_pull=2, height_pull=200 missed in 60 s)",
 "dp20hp500": "+ depth_pull=2, height_pull=500 (the same three seeds)",
}
runs = collections.defaultdict(dict)
for d in sorted(root.iterdir()):
    f = d / "eval_hard_static.json"
    if not d.is_dir() or not f.exists():
        continue
    name, seed = d.name.rsplit("_s", 1)
    if name not in LABEL:
        continue
    m = json.load(open(f))["metrics"]
    runs[name][int(seed)] = tuple(m[k]["mean"] for k in ("reward", "success", "survival", "depth_error"))
rows = ["| variant | seed: success / survival / depth error [m] | at the level |", "|---|---|---:|"]
for name in LABEL:
    if name not in runs:
        continue
    cells, lvl = [], 0
    for s, (r, su, sv, de) in sorted(runs[name].items()):
        ok = su >= 0.38 and sv >= 0.97
        lvl += ok
        cells.append(f"{s}: {'**' if ok else ''}{su:.3f} / {100*sv:.1f} %{'**' if ok else ''} / {de:.2f}")
    rows.append(f"| {LABEL[name]} | {'; '.join(cells)} | {lvl} of {len(cells)} |")
print("\n".join(rows))
