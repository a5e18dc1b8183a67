import sys, numpy as np, tempfile
from newton_servo.cli.train import build_parser, resolve_config
import newton_servo.rl.diff_policy as D
hold = sys.argv[1] == "hold"
args = build_parser().parse_args(["--algorithm", "apg", "--config", "configs/apg_5s_cpu.json", "--num-envs", "8", "--set", "iterations=12",
    "--set", "apg.horizon=128", "--set", "apg.time_limit_s=0", "--set", "apg.crash_weight=0.05", "--set", f"apg.hold_crashed={'true' if hold else 'false'}", "--seed", "26", "--device", "cpu"])
cfg = resolve_config(args)
orig = D.PolicyRollout.advance
k = [0]
def advance(self, horizon=None, resets=True):
    k[0] += 1
    T = self.cfg.horizon
    qd = np.stack([s.body_qd.numpy()[self.servo.drone_body::self.servo.bodies_per_world] for s in self.states])  # (steps, envs, 6)
    rate = np.linalg.norm(qd[..., 3:], axis=-1); speed = np.linalg.norm(qd[..., :3], axis=-1)
    alive = np.stack([a.numpy() for a in self.alive])
    terms = self.terms.numpy()
    crashed = alive[-1] == 0
    print(f"window {k[0]:2d}: crashed {crashed.sum()}, max rate {np.nanmax(rate):9.3g} rad/s, max speed {np.nanmax(speed):9.3g} m/s, "
          f"window return min {terms.sum(1).min():9.3g}, worst term column {np.abs(terms).max(0).argmax()}")
    return orig(self, horizon, resets)
D.PolicyRollout.advance = advance
from newton_servo.rl.apg import train_apg
with tempfile.TemporaryDirectory() as d:
    train_apg(cfg, d + "/run", quiet=True)
