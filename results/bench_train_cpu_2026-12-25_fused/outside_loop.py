import time, tempfile, csv, collections
import newton_servo.rl.logger as L
import newton_servo.rl.runner as R
acc = collections.defaultdict(float); cnt = collections.Counter()
def timed(cls, name):
    f = getattr(cls, name)
    def g(*a, **k):
        t = time.perf_counter(); r = f(*a, **k); acc[name] += time.perf_counter() - t; cnt[name] += 1; return r
    setattr(cls, name, g)
for n in ("row", "write", "report"): timed(L.IterationLog, n)
for cls in R.__dict__.values():
    if isinstance(cls, type) and hasattr(cls, "save") and hasattr(cls, "learn"): timed(cls, "save"); print("runner", cls)
from newton_servo.rl.train import train
from newton_servo.rl.train_config import make_train_config
cfg = make_train_config("cpu", 128, 0, iterations=100, save_interval=50)
with tempfile.TemporaryDirectory() as d:
    runner = train(cfg, f"{d}/run", quiet=True)
    rows = runner.history
it = sum(r["collect_s"] + r["learn_s"] for r in rows)
print(f"train_wall {runner.train_wall_s:.3f} iterations {it:.3f} outside {runner.train_wall_s - it:.3f}")
for k in acc: print(k, cnt[k], f"{acc[k]*1e3:.1f} ms total, {acc[k]/cnt[k]*1e3:.2f} ms each")
