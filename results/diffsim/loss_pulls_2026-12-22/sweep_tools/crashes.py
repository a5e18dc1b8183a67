import sys, dataclasses, numpy as np
from newton_servo.control.diff_rollout import RolloutConfig
from newton_servo.evaluation.jobs import agent_setup
from newton_servo.rl.diff_policy import PolicyRollout
from newton_servo.runio import load_checkpoint
ck = f"/tmp/sweep/runs/{sys.argv[1]}/model_best.pt"
setup = agent_setup(ck, "cpu"); saved = load_checkpoint(ck)
train, state = saved["infos"]["newton_servo"]["train"], saved["actor_state_dict"]
params = [state[k].numpy() for k in state if k.startswith("mlp.") and k.endswith((".weight", ".bias"))]
n = 200
env_cfg = dataclasses.replace(setup.env_cfg, task=setup.task)
ro = PolicyRollout(env_cfg, RolloutConfig(num_envs=n, horizon=1), (64, 64), "elu")
ro.set_parameters(params); ro.start(1000)
flying = np.ones(n, bool); crash_t = np.full(n, -1); crash_h = np.zeros(n); crash_vz = np.zeros(n); gz = np.zeros(n)
for step in range(500):
    ro.forward()
    f = ro.flying()
    new = flying & ~f
    b = ro.body[1]
    h = b["pos_w"].numpy()[:, 2]; g = b["gravity_b"].numpy()[:, 2]; v = ro.states[ro.dec].body_qd.numpy().reshape(n, -1, 6)[:, ro.servo.drone_body, 2]
    crash_t[new] = step; crash_h[new] = h[new]; crash_vz[new] = v[new]; gz[new] = g[new]
    flying &= f
    ro.advance(resets=False)
c = crash_t >= 0
print(sys.argv[1], "crashed", c.sum(), "t[s]", np.round(crash_t[c] * 0.02, 2)[:15], "h", np.round(crash_h[c], 2)[:15], "vz", np.round(crash_vz[c], 1)[:15], "g_z", np.round(gz[c], 2)[:15])
