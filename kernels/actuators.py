"""The vehicle behind the wrench (issue 26): an X-quadrotor's four rotors with motor lag, air drag and wind.

Body frame +x forward, +y left, +z up; rotor i sits at (x_i, y_i) = a (X_i, Y_i) with a = L / sqrt(2) (L: centre to
rotor axis) and pushes f_i along body +z. Numbering and spin follow the Crazyflie firmware's force-torque mixer
(power_distribution_quadrotor.c) and L2F's crazyflie parameters:

    rotor  place        X   Y   s (reaction torque sign)
    0      front-right  +1  -1  -1  (spins counter-clockwise seen from above)
    1      back-right   -1  -1  +1  (clockwise)
    2      back-left    -1  +1  -1  (counter-clockwise)
    3      front-left   +1  +1  +1  (clockwise)

    T = sum f_i;  Mx = sum y_i f_i = a (-f0 - f1 + f2 + f3)   (more thrust on the +y side rolls about +x)
    My = -sum x_i f_i = a (-f0 + f1 + f2 - f3)                (more thrust behind pitches about +y, nose down)
    Mz = kappa sum s_i f_i = kappa (-f0 + f1 - f2 + f3)       (kappa: the torque-to-thrust ratio [m])

Motor lag per rotor, exact over a substep: x += (1 - exp(-dt / tau)) (u - x), tau = tau_rise if u > x else tau_fall.
Drag in the world frame: F = -k (v - w) - c |v - w| (v - w). Gusts: an Ornstein-Uhlenbeck process per axis,
g <- g e^{-dt/tau_g} + sigma sqrt(1 - e^{-2 dt/tau_g}) xi, xi ~ N(0, 1), exact over a policy step.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from newton_servo.kernels.params import TaskConsts

ROLL_SIGNS = (-1.0, -1.0, 1.0, 1.0)
"""Y_i: the sign of each rotor's roll moment arm (y_i = a Y_i)."""
PITCH_SIGNS = (-1.0, 1.0, 1.0, -1.0)
"""-X_i: the sign of each rotor's pitch moment arm (-x_i = a (-X_i))."""
YAW_SIGNS = (-1.0, 1.0, -1.0, 1.0)
"""s_i: the sign of each rotor's reaction torque about body +z."""
_ROLL = wp.constant(wp.vec4(*ROLL_SIGNS))
_PITCH = wp.constant(wp.vec4(*PITCH_SIGNS))
_YAW = wp.constant(wp.vec4(*YAW_SIGNS))


@wp.struct
class VehicleParams:
    """One environment's vehicle, in a (N,) array so that domain randomisation can rewrite one env's values."""

    rotor_max_thrust_n: float
    """f_max = T_max / 4, T_max = thrust-to-weight x m g [N]."""
    arm_length_m: float
    """L: centre to rotor axis [m] (scene attribute)."""
    torque_to_thrust_m: float
    """kappa: yaw reaction moment per newton of rotor thrust [m] (scene attribute)."""
    tau_rise_s: float
    """Motor time constant while the command is above the thrust [s] (scene attribute)."""
    tau_fall_s: float
    """Motor time constant while the command is below it [s] (scene attribute)."""
    drag_linear_n_s_m: float
    """k: F = -k (v - w) [N s/m] (AirConfig)."""
    drag_quadratic_n_s2_m2: float
    """c: F = -c |v - w| (v - w) [N s^2/m^2] (AirConfig)."""
    thrust_scale: float
    """This env's thrust per unit of action over the nominal (domain randomisation; 1 nominal): scales the ideal
    wrench's force, and `rotor_max_thrust_n` is the nominal limit times it."""
    moment_scale: float
    """This env's body moments per unit of action over the nominal (domain randomisation; 1 nominal)."""


@wp.func
def scaled_wrench(w: wp.spatial_vector, v: VehicleParams) -> wp.spatial_vector:
    """The commanded body wrench of this env's vehicle: force and moments times its randomised scales."""
    return wp.spatial_vector(v.thrust_scale * wp.spatial_top(w), v.moment_scale * wp.spatial_bottom(w))


@wp.struct
class AirConsts:
    """Wind of every environment (`newton_servo.config.realism.AirConfig`, policy step from SimConfig)."""

    policy_dt_s: float
    wind_speed_max_mps: float
    gust_std_mps: float
    gust_time_constant_s: float


def vehicle_params_array(n: int, device, **values) -> wp.array:
    """A (n,) VehicleParams array; each field (all are required, by name) a scalar for every env or a (n,) sequence.

    The names match `SceneInfo.rotors` (RotorInfo) and AirConfig, so the env can pass
    `rotor_max_thrust_n=consts.max_thrust_n / 4, **vars(scene.rotors), drag_linear_n_s_m=air.drag_linear_n_s_m, ...`.
    """
    names = list(VehicleParams.vars)
    if sorted(values) != sorted(names):
        missing, extra = sorted(set(names) - set(values)), sorted(set(values) - set(names))
        raise TypeError(f"vehicle_params_array needs exactly the fields {names} (missing {missing}, unknown {extra})")
    table = np.zeros(n, dtype=VehicleParams.numpy_dtype())
    for name, v in values.items():
        table[name] = np.broadcast_to(np.asarray(v, dtype=np.float32), (n,))
    return wp.array(table, dtype=VehicleParams, device=device)


@wp.func
def mix_x_rotors(thrust: float, torque_b: wp.vec3, v: VehicleParams) -> wp.vec4:
    """Rotor thrusts in [0, f_max] for a collective thrust [N] and body moments [N m].

    Exact inverse of the geometry above where every rotor fits: f = T/4 + r + s y with the roll/pitch part
    r_i = (Mx Y_i + My (-X_i)) / (4a) and the yaw part y = Mz / (4 kappa). Diagonal rotors spin alike, so
    the pair {0, 2} is (c - y) -/+ rho and the pair {1, 3} is (c + y) -/+ rho'. Otherwise, saturating by priority
    (yaw gives first, then the collective thrust, roll and pitch last):
      1. roll and pitch are scaled down together (same ratio, so the direction holds) only when their spread alone
         cannot fit, max |r_i| > f_max / 2, and then just so that it fits at the mid thrust f_max / 2;
      2. the collective c = T/4 moves (up or down) as little as possible: to the nearest value at which some yaw
         between none and the commanded one fits;
      3. the yaw is the largest share (a factor in [0, 1]) of the commanded one that fits at that collective.
    A feasible command is reproduced exactly (to rounding): feasibility already bounds max |r_i| by f_max / 2
    (within a diagonal pair the yaw cancels) and makes c and the full yaw fit together.
    """
    f_max = v.rotor_max_thrust_n
    half = 0.5 * f_max
    a4 = 4.0 * v.arm_length_m * 0.70710678118654752
    rho = (torque_b[0] + torque_b[1]) / a4  # rotor 2's roll/pitch part; rotor 0's is -rho
    rho2 = (torque_b[0] - torque_b[1]) / a4  # rotor 3's; rotor 1's is -rho2
    m = wp.max(wp.abs(rho), wp.abs(rho2))
    if m > half:  # 1. roll and pitch
        k = half / m
        rho = rho * k
        rho2 = rho2 * k
    p = wp.abs(rho)
    q = wp.abs(rho2)
    c = 0.25 * thrust
    eta = torque_b[2] / (4.0 * v.torque_to_thrust_m)
    y_lo = wp.min(0.0, eta)
    y_hi = wp.max(0.0, eta)
    # 2. pair {0,2} needs p <= c - y <= f_max - p, pair {1,3} needs q <= c + y <= f_max - q, for y between 0 and eta
    y1 = wp.clamp(0.5 * (q - p), y_lo, y_hi)
    c_lo = wp.max(p + y1, q - y1)
    y2 = wp.clamp(0.5 * (p - q), y_lo, y_hi)
    c_hi = wp.min(f_max - p + y2, f_max - q - y2)
    c = wp.clamp(c, c_lo, c_hi)
    # 3. the yaw nearest the command that both pairs allow at this collective
    y = wp.clamp(eta, wp.max(c - f_max + p, q - c), wp.min(c - p, f_max - q - c))
    # the clamps are for rounding only; written out, not as a loop assigning the vector's components in place, whose
    # adjoint Warp doubled (tests/kernels/test_actuators.py checks the mixer's gradient against finite differences)
    return wp.vec4(wp.clamp(c - y - rho, 0.0, f_max), wp.clamp(c + y - rho2, 0.0, f_max),
                   wp.clamp(c - y + rho, 0.0, f_max), wp.clamp(c + y + rho2, 0.0, f_max))


@wp.func
def rotor_wrench_b(f: wp.vec4, v: VehicleParams) -> wp.spatial_vector:
    """(force_b, torque_b) of four rotor thrusts [N] on the geometry above."""
    a = v.arm_length_m * 0.70710678118654752
    torque = wp.vec3(a * wp.dot(_ROLL, f), a * wp.dot(_PITCH, f), v.torque_to_thrust_m * wp.dot(_YAW, f))
    return wp.spatial_vector(wp.vec3(0.0, 0.0, f[0] + f[1] + f[2] + f[3]), torque)


@wp.func
def lag_motor(x: float, u: float, v: VehicleParams, dt: float) -> float:
    """First-order lag of a rotor's thrust x towards its command u over dt, exact for a held command."""
    tau = wp.where(u > x, v.tau_rise_s, v.tau_fall_s)
    return x + (1.0 - wp.exp(-dt / tau)) * (u - x)


@wp.func
def air_drag_w(vel_w: wp.vec3, wind_w: wp.vec3, v: VehicleParams) -> wp.vec3:
    """Drag on the body moving at vel_w through air moving at wind_w [N], world frame."""
    rel = vel_w - wind_w
    return -(v.drag_linear_n_s_m + v.drag_quadratic_n_s2_m2 * wp.length(rel)) * rel


@wp.kernel
def mix_rotors(
    wrench_b: wp.array[wp.spatial_vector],
    vehicle: wp.array[VehicleParams],
    # outputs
    rotor_cmd: wp.array2d[wp.float32],
):
    """Once per policy step: each env's ideal body wrench -> four rotor thrust commands [N]."""
    env = wp.tid()
    w = scaled_wrench(wrench_b[env], vehicle[env])
    f = mix_x_rotors(wp.spatial_top(w)[2], wp.spatial_bottom(w), vehicle[env])
    rotor_cmd[env, 0] = f[0]
    rotor_cmd[env, 1] = f[1]
    rotor_cmd[env, 2] = f[2]
    rotor_cmd[env, 3] = f[3]


@wp.kernel
def apply_vehicle_wrench(
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
    wrench_b: wp.array[wp.spatial_vector],
    rotor_cmd: wp.array2d[wp.float32],
    vehicle: wp.array[VehicleParams],
    wind_w: wp.array[wp.vec3],
    use_rotors: int,
    dt: float,
    bodies_per_world: int,
    drone_body: int,
    rotor_thrust: wp.array2d[wp.float32],
    # outputs
    rotor_thrust_out: wp.array2d[wp.float32],
    body_f: wp.array[wp.spatial_vector],
):
    """Every physics substep: the drone's world-frame wrench, from the lagged rotors (use_rotors != 0) or the ideal
    `wrench_b`, plus air drag against `wind_w`. The rotors' thrusts go from `rotor_thrust` to `rotor_thrust_out`: the
    environment passes one array as both, a differentiable rollout one per substep. Without rotors neither is
    touched."""
    env = wp.tid()
    b = env * bodies_per_world + drone_body
    v = vehicle[env]
    w = scaled_wrench(wrench_b[env], v)
    if use_rotors != 0:
        f0 = lag_motor(rotor_thrust[env, 0], rotor_cmd[env, 0], v, dt)
        f1 = lag_motor(rotor_thrust[env, 1], rotor_cmd[env, 1], v, dt)
        f2 = lag_motor(rotor_thrust[env, 2], rotor_cmd[env, 2], v, dt)
        f3 = lag_motor(rotor_thrust[env, 3], rotor_cmd[env, 3], v, dt)
        rotor_thrust_out[env, 0] = f0
        rotor_thrust_out[env, 1] = f1
        rotor_thrust_out[env, 2] = f2
        rotor_thrust_out[env, 3] = f3
        w = rotor_wrench_b(wp.vec4(f0, f1, f2, f3), v)
    q = wp.transform_get_rotation(body_q[b])
    force_w = wp.quat_rotate(q, wp.spatial_top(w)) + air_drag_w(wp.spatial_top(body_qd[b]), wind_w[env], v)
    body_f[b] = wp.spatial_vector(force_w, wp.quat_rotate(q, wp.spatial_bottom(w)))


@wp.kernel
def reset_rotors(
    reset_mask: wp.array[wp.int32],
    consts: TaskConsts,
    vehicle: wp.array[VehicleParams],
    # in/out
    rotor_thrust: wp.array2d[wp.float32],
):
    """Rotors of every reset env (mask 1) at what the reset action commands; others are untouched."""
    env = wp.tid()
    if reset_mask[env] == 0:
        return
    # the reset smoothed action is 0: process_actions' collective at a~_T = 0 is max_thrust_n / 2, moments 0
    v = vehicle[env]
    f = mix_x_rotors(0.5 * consts.max_thrust_n * v.thrust_scale, wp.vec3(0.0, 0.0, 0.0), v)
    for i in range(4):
        rotor_thrust[env, i] = f[i]


@wp.kernel
def advance_wind(
    reset_mask: wp.array[wp.int32],
    air: AirConsts,
    # in/out
    rng_state: wp.array[wp.uint32],
    wind_const_w: wp.array[wp.vec3],
    gust_w: wp.array[wp.vec3],
    # outputs
    wind_w: wp.array[wp.vec3],
):
    """Once per policy step: a reset env (mask 1) draws its episode's constant wind (horizontal, heading uniform,
    speed uniform in [0, max]) and a gust from the stationary N(0, sigma^2); the others advance their gust by one
    exact OU step. A zero wind speed or gust std draws nothing, so still air leaves the RNG stream as it was."""
    env = wp.tid()
    rng = rng_state[env]
    sigma = air.gust_std_mps
    g = gust_w[env]
    if reset_mask[env] != 0:
        wind = wp.vec3(0.0, 0.0, 0.0)
        if air.wind_speed_max_mps > 0.0:
            heading = wp.randf(rng, 0.0, 2.0 * wp.pi)
            speed = wp.randf(rng, 0.0, air.wind_speed_max_mps)
            wind = wp.vec3(speed * wp.cos(heading), speed * wp.sin(heading), 0.0)
        wind_const_w[env] = wind
        g = wp.vec3(0.0, 0.0, 0.0)
        if sigma > 0.0:
            g = sigma * wp.vec3(wp.randn(rng), wp.randn(rng), wp.randn(rng))
    elif sigma > 0.0:
        decay = wp.exp(-air.policy_dt_s / air.gust_time_constant_s)
        s = sigma * wp.sqrt(1.0 - decay * decay)
        g = decay * g + s * wp.vec3(wp.randn(rng), wp.randn(rng), wp.randn(rng))
    rng_state[env] = rng
    gust_w[env] = g
    wind_w[env] = wind_const_w[env] + g


def launch_mix_rotors(wrench_b, vehicle, rotor_cmd):
    """Launcher of `mix_rotors`."""
    wp.launch(mix_rotors, dim=wrench_b.shape[0], inputs=[wrench_b, vehicle], outputs=[rotor_cmd],
              device=wrench_b.device)


def launch_apply_vehicle_wrench(state, wrench_b, rotor_cmd, vehicle, wind_w, use_rotors, dt, bodies_per_world,
                                drone_body, rotor_thrust, rotor_thrust_out=None):
    """Launcher of `apply_vehicle_wrench` from `state.body_q`, `state.body_qd` into `state.body_f`; the rotors'
    thrusts updated in place unless `rotor_thrust_out` is given."""
    wp.launch(
        apply_vehicle_wrench,
        dim=wrench_b.shape[0],
        inputs=[state.body_q, state.body_qd, wrench_b, rotor_cmd, vehicle, wind_w, int(use_rotors), float(dt),
                int(bodies_per_world), int(drone_body), rotor_thrust],
        outputs=[rotor_thrust if rotor_thrust_out is None else rotor_thrust_out, state.body_f],
        device=wrench_b.device,
    )


def launch_reset_rotors(reset_mask, consts, vehicle, rotor_thrust):
    """Launcher of `reset_rotors` (right after `reset_envs`, which writes `reset_mask`)."""
    wp.launch(reset_rotors, dim=reset_mask.shape[0], inputs=[reset_mask, consts, vehicle], outputs=[rotor_thrust],
              device=reset_mask.device)


def launch_advance_wind(reset_mask, air, rng_state, wind_const_w, gust_w, wind_w):
    """Launcher of `advance_wind`."""
    wp.launch(advance_wind, dim=reset_mask.shape[0], inputs=[reset_mask, air],
              outputs=[rng_state, wind_const_w, gust_w, wind_w], device=reset_mask.device)
