"""Run SHAC sweep jobs N at a time, from the repository root: `python sweep.py JOBS N`; JOBS lines
'name seed iterations [k=v ...]'; runs under /tmp/sweep/runs, results appended to /tmp/sweep/results.txt."""
import json, os, subprocess, sys, time, pathlib
jobs_file, par = sys.argv[1], int(sys.argv[2])
root = pathlib.Path("/tmp/sweep/runs"); root.mkdir(exist_ok=True)
jobs = [l.split() for l in open(jobs_file) if l.strip() and not l.startswith("#")]
env = dict(os.environ, OMP_NUM_THREADS="1" if par > 1 else "2", MKL_NUM_THREADS="1" if par > 1 else "2")
running = []
def summary(d):
    f = d / "eval_hard_static.json"
    if not f.exists(): return None
    m = json.load(open(f))["metrics"]
    return {k: round(m[k]["mean"], 4) for k in ("reward", "success", "survival", "depth_error", "center_error")}
while jobs or running:
    while jobs and len(running) < par:
        name, seed, iters, *extra = jobs.pop(0)
        d = root / f"{name}_s{seed}"
        if (d / "eval_hard_static.json").exists():
            continue
        if d.exists(): subprocess.run(["rm", "-rf", str(d)])
        cmd = [sys.executable, "scripts/train.py", "--algorithm", "shac", "--seed", seed,
               "--iterations", iters, "--run-dir", str(d), "--set", "policy_selection=best",
               "--set", "apg.critic_lambda=0.95", "--set", "apg.critic_epochs=4", "--print-every", "50"]
        for e in extra: cmd += ["--set", e]
        log = open(f"/tmp/sweep/runs/{name}_s{seed}.log", "w")
        running.append((name, seed, d, subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env), time.time()))
    time.sleep(2)
    for r in list(running):
        if r[3].poll() is not None:
            running.remove(r)
            s = summary(r[2])
            line = f"{r[0]} s{r[1]} rc={r[3].returncode} {time.time()-r[4]:.0f}s {s}"
            ok = s and s["success"] >= 0.38 and s["survival"] >= 0.97
            print(line + (" LEVEL" if ok else ""), flush=True)
            open("/tmp/sweep/results.txt", "a").write(line + (" LEVEL" if ok else "") + "\n")
