"""The table of this folder's SHAC runs on one H100, from their training logs (python summarise.py)."""
import pathlib
import re

rows = ["| batch | window graphs | config | envs | seed | training [s] | windows | ms a window | env-steps | reward | "
        "success | survival | centre error | depth error [m] | at the level |", "|---|---|---|---:|---:|---:|---:|---:|---:|"
        "---:|---:|---:|---:|---:|---|"]
GRAPHS = {"a": "Warp only (torch eager between)", "b": "Warp + torch", "c": "Warp + torch", "d": "Warp + torch",
          "e": "Warp + torch"}
for log in sorted(pathlib.Path(__file__).parent.glob("*/shac_*.log")):
    if log.parent.name.startswith("e_"):  # batch e's rows come from its evaluations below
        continue
    text = log.read_text()
    t = re.search(r"trained in ([0-9.]+) s \(([0-9]+) iterations, ([0-9,]+) env-steps", text)
    e = re.search(r"\| SHAC \(full\) \| ([0-9.]+) \+- [0-9.]+ \| [0-9.]+ \+- [0-9.]+ \| ([0-9.]+) \+- [0-9.]+ \| "
                  r"([0-9.]+) \+- [0-9.]+ \| [0-9.]+ \+- [0-9.]+ \| ([0-9.]+) \+- [0-9.]+ \| ([0-9.]+)", text)
    m = re.match(r"shac_(.+)_n?(\d+)_s(\d+)\.log", log.name.replace("_n4096", "_4096").replace("_n8192", "_8192"))
    if not (t and e and m):
        continue
    config, n, seed = m.groups()
    reward, centre, depth, success, survival = map(float, e.groups())
    level = success >= 0.38 and survival >= 0.97
    batch = log.parent.name[0]
    cfg = {"5s": "shac_5s_gpu", "5s_gpu": "shac_5s_gpu", "12s_probe": "shac_12s_gpu", "12s_gpu": "shac_12s_gpu"}[config]
    rows.append(f"| {batch} | {GRAPHS[batch]} | {cfg} | {int(n):,} | {seed} | {t.group(1)} | {t.group(2)} | "
                f"{1e3 * float(t.group(1)) / int(t.group(2)):.0f} | {t.group(3)} | {reward:.2f} | {success:.3f} | "
                f"{survival:.3f} | {centre:.4f} | {depth:.3f} | {'yes' if level else 'no'} |")
# batch e: its logs did not all come back from the device; the runs' evaluations and the driver's lines instead
import json  # noqa: E402

for line in (pathlib.Path(__file__).parent / "e_8192" / "drive.txt").read_text().splitlines():
    d = re.search(r"(shac_12s_gpu_n(\d+)_s(\d+)) rc=0 .*: ([0-9.]+) s, (\d+) windows, ([0-9,]+) env-steps", line)
    if not d:
        continue
    name, n, seed, secs, windows, steps = d.groups()
    m = json.loads((pathlib.Path(__file__).parent / "e_8192" / name / "eval_hard_static.json").read_text())["metrics"]
    r, su, sv, c, de = (m[k]["mean"] for k in ("reward", "success", "survival", "center_error", "depth_error"))
    rows.append(f"| e | {GRAPHS['e']} | shac_12s_gpu | {int(n):,} | {seed} | {secs} | {windows} | "
                f"{1e3 * float(secs) / int(windows):.0f} | {steps} | {r:.2f} | {su:.3f} | {sv:.3f} | {c:.4f} | {de:.3f} | "
                f"{'yes' if su >= 0.38 and sv >= 0.97 else 'no'} |")
print("\n".join(rows))
