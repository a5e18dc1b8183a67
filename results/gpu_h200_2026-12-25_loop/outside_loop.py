"""Where the main job's training time outside its iterations goes: `train.py`'s "trained in" (the whole `learn()`)
against the iterations' collection + update, with the pieces of the loop outside them timed one by one.
Usage: python outside_loop.py DEVICE SEED RUN_DIR [--set k=v ...] (the main job's config, as train.py builds it)."""
import collections, sys, time
import newton_servo.rl.logger as L
import newton_servo.rl.runner as R
import newton_servo.rl.selection as S
from rsl_rl.utils.logger import Logger

acc, cnt = collections.defaultdict(float), collections.Counter()
state = {"in_learn": False}


def timed(cls, name, label=None):
    f = getattr(cls, name)
    label = label or f"{cls.__name__}.{name}"

    def g(*a, **k):
        key = label if state["in_learn"] or not label.startswith("Logger") else label + " (before the clock)"
        t = time.perf_counter()
        r = f(*a, **k)
        acc[key] += time.perf_counter() - t
        cnt[key] += 1
        return r
    setattr(cls, name, g)


for n in ("row", "write", "report"):
    timed(L.IterationLog, n)
timed(R.ServoRunner, "save")
_learn = R.ServoRunner.learn


def learn(self, *a, **k):
    state["in_learn"] = True
    try:
        return _learn(self, *a, **k)
    finally:
        state["in_learn"] = False


R.ServoRunner.learn = learn
timed(S.BestPolicy, "__call__")
timed(Logger, "init_logging_writer")
from newton_servo.sim.env import ServoEnv  # noqa: E402
timed(ServoEnv, "set_task_params")
timed(ServoEnv, "get_observations")
from newton_servo.cli.train import build_parser, resolve_config  # noqa: E402
from newton_servo.rl.train import train  # noqa: E402

device, seed, run_dir, *rest = sys.argv[1:]
import newton_servo  # noqa: E402
print("newton_servo from", __import__("os").path.relpath(newton_servo.__file__))  # (relative: the tree it ran from)
args = build_parser().parse_args(["--device", device, "--seed", seed, *rest])
cfg = resolve_config(args)
runner = train(cfg, run_dir, quiet=True)
rows = runner.history
inside = sum(r["collect_s"] + r["learn_s"] for r in rows)
print(f"device {device}: {len(rows)} iterations; learn() {runner.train_wall_s:.3f} s, iterations {inside:.3f} s, "
      f"outside {runner.train_wall_s - inside:.3f} s ({(runner.train_wall_s - inside) / len(rows) * 1e3:.2f} ms an "
      "iteration)")
print("| piece | calls | total ms | ms a call |\n|---|---:|---:|---:|")
for k in sorted(acc, key=acc.get, reverse=True):
    print(f"| {k} | {cnt[k]} | {acc[k] * 1e3:.1f} | {acc[k] / cnt[k] * 1e3:.3f} |")
outside = [k for k in acc if k != "ServoEnv.set_task_params" and "before the clock" not in k]  # (inside the iterations' collection time)
print(f"| (outside, not timed above) | | {(runner.train_wall_s - inside - sum(acc[k] for k in outside)) * 1e3:.1f} | |")
