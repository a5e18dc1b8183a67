"""The actor's observation inside a differentiable rollout (issue 29), from the body state and the analytic cue, on
the `wp.Tape`. Its layers follow as torch on the same memory (`newton_servo.rl.tape_mlp`)."""

from __future__ import annotations

import warp as wp


@wp.kernel
def compute_policy_obs(
    lin_vel_b: wp.array[wp.vec3],
    ang_vel_b: wp.array[wp.vec3],
    gravity_b: wp.array[wp.vec3],
    cue: wp.array[wp.vec4],
    # outputs
    obs: wp.array2d[wp.float32],
):
    """The 12D observation [v_b, omega_b, g_b, u, v, d] (SPEC 3) with the cue weighted by its soft visibility (a lost
    target reads as zeros, as in the rasterised environment)."""
    env = wp.tid()
    lv = lin_vel_b[env]
    av = ang_vel_b[env]
    g = gravity_b[env]
    c = cue[env]
    for k in range(3):
        obs[env, k] = lv[k]
        obs[env, 3 + k] = av[k]
        obs[env, 6 + k] = g[k]
        obs[env, 9 + k] = c[3] * c[k]


def launch_compute_policy_obs(body: dict, cue, obs) -> None:
    """Launcher of `compute_policy_obs`; `body` holds the body-state arrays by name."""
    wp.launch(compute_policy_obs, dim=obs.shape[0],
              inputs=[body["lin_vel_b"], body["ang_vel_b"], body["gravity_b"], cue],
              outputs=[obs], device=obs.device)
