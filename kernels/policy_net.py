"""The actor's observation inside a differentiable rollout (issue 29), from the body state and the analytic cue, on
the `wp.Tape`. Its layers follow as torch on the same memory (`newton_servo.rl.tape_mlp`); with exploration
(`apg.exploration_std`) a Gaussian drawn before the window is added to their output."""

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


@wp.kernel
def draw_action_noise(
    std: float,
    # in/out
    rng_state: wp.array[wp.uint32],
    # outputs
    noise: wp.array3d[wp.float32],
):
    """The exploration noise of each of a window's T steps (rows) and 4 action channels, per environment: N(0, std^2)
    from the environment's own stream, drawn before the window, off the tape."""
    env = wp.tid()
    rng = rng_state[env]
    for t in range(noise.shape[0]):
        for k in range(4):
            noise[t, env, k] = std * wp.randn(rng)
    rng_state[env] = rng


@wp.kernel
def add_action_noise(
    actions: wp.array2d[wp.float32],
    noise: wp.array3d[wp.float32],
    step: int,
    # outputs
    noisy: wp.array2d[wp.float32],
):
    """The actor's raw action plus step `step`'s drawn noise, on the tape (its adjoint passes the gradient to the
    mean unchanged: the reparameterised Gaussian actor of SHAC)."""
    env, k = wp.tid()
    noisy[env, k] = actions[env, k] + noise[step, env, k]


def launch_draw_action_noise(std: float, rng_state, noise) -> None:
    """Launcher of `draw_action_noise` over the environments."""
    wp.launch(draw_action_noise, dim=noise.shape[1], inputs=[float(std)], outputs=[rng_state, noise],
              device=noise.device)


def launch_add_action_noise(actions, noise, step: int, noisy) -> None:
    """Launcher of `add_action_noise` over (environment, channel)."""
    wp.launch(add_action_noise, dim=noisy.shape, inputs=[actions, noise, int(step)], outputs=[noisy],
              device=noisy.device)
