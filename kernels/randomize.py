"""Per-episode domain randomisation of the vehicle, its camera and the target (issue 26), drawn on the device at
reset.

Each reset environment draws, in this order, a factor uniform in [lo, hi] for its mass, inertia, thrust, moments and
motor time constants, a camera pitch offset, then (only where any of them is randomised) a focal-length factor, a
target-size factor and a target hue offset, from its own RNG stream (`dr_rng`, not the reset's), so the draws are a
pure function of that stream and the ranges: a seed replays the same episodes, and turning randomisation on leaves
the reset and noise draws as they were. The
mass and inertia go into Newton's model arrays (the solvers read them every substep), the rest into the
environment's `VehicleParams`; the pitch turns the camera's world transform after every body-state update, and
`randomize_views` puts the focal length, target size and colour into what each perception path draws with (the
rasteriser's per-environment intrinsics and target look; for the ray tracer, also Newton's `shape_scale` and
`shape_color` of each world's target), so both paths see them.
"""

from __future__ import annotations

import math

import warp as wp

from newton_servo.kernels.actuators import VehicleParams

DRAWS = ("mass_scale", "inertia_scale", "thrust_scale", "moment_scale", "motor_tau_scale", "camera_pitch_rad",
         "focal_scale", "target_radius_scale", "target_hue_deg")
"""The columns of the draws' record (`scales`), in the order they are drawn."""
NO_DRAW = (1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 1.0, 1.0, 0.0)
"""The record of a nominal episode (factors 1, offsets 0)."""


@wp.struct
class RandomizationConsts:
    """The ranges (`newton_servo.config.realism.RandomizationConfig`), each a (lo, hi) factor as a vec2."""

    mass_scale: wp.vec2
    inertia_scale: wp.vec2
    thrust_scale: wp.vec2
    moment_scale: wp.vec2
    motor_tau_scale: wp.vec2
    camera_pitch_rad: wp.vec2
    focal_scale: wp.vec2
    target_radius_scale: wp.vec2
    target_hue_deg: wp.vec2
    views: int
    """1 where any of the last three is randomised; 0 draws them not at all (the vehicle draws' stream as before)."""


def make_randomization_consts(randomization) -> RandomizationConsts:
    """The struct from a RandomizationConfig (read by field name: kernels sit below the config)."""
    out = RandomizationConsts()
    for name in RandomizationConsts.vars:
        if name == "views":
            out.views = int(randomization.views)
        elif name == "camera_pitch_rad":
            setattr(out, name, wp.vec2(*(math.radians(float(x)) for x in randomization.camera_pitch_deg)))
        else:
            setattr(out, name, wp.vec2(*(float(x) for x in getattr(randomization, name))))
    return out


@wp.kernel
def randomize_vehicles(
    reset_mask: wp.array[wp.int32],
    ranges: RandomizationConsts,
    nominal: VehicleParams,
    nominal_mass_kg: float,
    nominal_inertia: wp.mat33,
    bodies_per_world: int,
    drone_body: int,
    focal_levels: int,
    # in/out
    dr_rng: wp.array[wp.uint32],
    # outputs
    vehicle: wp.array[VehicleParams],
    body_mass: wp.array[wp.float32],
    body_inv_mass: wp.array[wp.float32],
    body_inertia: wp.array[wp.mat33],
    body_inv_inertia: wp.array[wp.mat33],
    scales: wp.array2d[wp.float32],
):
    """A new vehicle for every reset environment (mask 1; an empty mask: every one); `scales` (N, DRAWS) records
    what was drawn (module `DRAWS`). With `focal_levels` > 1 the focal factor is rounded to the nearest of that many
    evenly spaced values of its range (the ray tracer's)."""
    env = wp.tid()
    if reset_mask.shape[0] > 0:
        if reset_mask[env] == 0:
            return
    rng = dr_rng[env]
    s_mass = wp.randf(rng, ranges.mass_scale[0], ranges.mass_scale[1])
    s_inertia = wp.randf(rng, ranges.inertia_scale[0], ranges.inertia_scale[1])
    s_thrust = wp.randf(rng, ranges.thrust_scale[0], ranges.thrust_scale[1])
    s_moment = wp.randf(rng, ranges.moment_scale[0], ranges.moment_scale[1])
    s_tau = wp.randf(rng, ranges.motor_tau_scale[0], ranges.motor_tau_scale[1])
    pitch = wp.randf(rng, ranges.camera_pitch_rad[0], ranges.camera_pitch_rad[1])
    f_lo = ranges.focal_scale[0]
    f_hi = ranges.focal_scale[1]
    s_focal = float(1.0)
    s_radius = float(1.0)
    hue = float(0.0)
    if ranges.views != 0:
        s_focal = wp.randf(rng, f_lo, f_hi)
        s_radius = wp.randf(rng, ranges.target_radius_scale[0], ranges.target_radius_scale[1])
        hue = wp.randf(rng, ranges.target_hue_deg[0], ranges.target_hue_deg[1])
    dr_rng[env] = rng
    if focal_levels > 1 and f_hi > f_lo:
        steps = float(focal_levels - 1)
        s_focal = f_lo + wp.round((s_focal - f_lo) / (f_hi - f_lo) * steps) / steps * (f_hi - f_lo)
    b = env * bodies_per_world + drone_body
    m = nominal_mass_kg * s_mass
    body_mass[b] = m
    body_inv_mass[b] = 1.0 / m
    inertia = nominal_inertia * s_inertia
    body_inertia[b] = inertia
    body_inv_inertia[b] = wp.inverse(inertia)
    v = nominal
    v.rotor_max_thrust_n = nominal.rotor_max_thrust_n * s_thrust
    v.thrust_scale = s_thrust
    v.moment_scale = s_moment
    v.tau_rise_s = nominal.tau_rise_s * s_tau
    v.tau_fall_s = nominal.tau_fall_s * s_tau
    vehicle[env] = v
    scales[env, 0] = s_mass
    scales[env, 1] = s_inertia
    scales[env, 2] = s_thrust
    scales[env, 3] = s_moment
    scales[env, 4] = s_tau
    scales[env, 5] = pitch
    scales[env, 6] = s_focal
    scales[env, 7] = s_radius
    scales[env, 8] = hue


@wp.kernel
def pitch_cameras(
    env_mask: wp.array[wp.int32],
    mount_q: wp.quat,
    scales: wp.array2d[wp.float32],
    # in/out
    cam_xform_w: wp.array[wp.transform],
):
    """Each selected env's camera (an empty mask: every one) pitched by its drawn offset about body y at the camera
    (up positive, as the scene's mount pitch): q <- q m^-1 R_y(-delta) m, m the mount's rotation."""
    env = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    x = cam_xform_w[env]
    r = wp.quat_from_axis_angle(wp.vec3(0.0, 1.0, 0.0), -scales[env, 5])
    q = wp.transform_get_rotation(x) * wp.quat_inverse(mount_q) * r * mount_q
    cam_xform_w[env] = wp.transform(wp.transform_get_translation(x), q)


def launch_pitch_cameras(env_mask, mount_q, scales, cam_xform_w) -> None:
    """Launcher of `pitch_cameras` (after each body-state update that wrote `cam_xform_w`)."""
    wp.launch(pitch_cameras, dim=cam_xform_w.shape[0], inputs=[env_mask, mount_q, scales], outputs=[cam_xform_w],
              device=cam_xform_w.device)


def launch_randomize_vehicles(reset_mask, ranges, nominal, nominal_mass_kg, nominal_inertia, bodies_per_world,
                              drone_body, focal_levels, dr_rng, vehicle, model, scales) -> None:
    """Launcher of `randomize_vehicles` into `vehicle`, `scales` and `model`'s mass and inertia arrays."""
    wp.launch(randomize_vehicles, dim=dr_rng.shape[0],
              inputs=[reset_mask, ranges, nominal, float(nominal_mass_kg), nominal_inertia, int(bodies_per_world),
                      int(drone_body), int(focal_levels)],
              outputs=[dr_rng, vehicle, model.body_mass, model.body_inv_mass, model.body_inertia,
                       model.body_inv_inertia, scales], device=dr_rng.device)


@wp.func
def rotate_hue(rgb: wp.vec3, offset_deg: float) -> wp.vec3:
    """An RGB colour in [0, 1] turned by `offset_deg` around the HSV hue circle, its saturation and value kept (an
    achromatic colour stays as it is)."""
    r = rgb[0]
    g = rgb[1]
    b = rgb[2]
    mx = wp.max(r, wp.max(g, b))
    mn = wp.min(r, wp.min(g, b))
    c = mx - mn
    if c <= 0.0:
        return rgb
    h = float(0.0)
    if mx == r:
        h = (g - b) / c
    elif mx == g:
        h = (b - r) / c + 2.0
    else:
        h = (r - g) / c + 4.0
    h = h * 60.0 + offset_deg
    h = h - 360.0 * wp.floor(h / 360.0)
    hp = h / 60.0
    x = c * (1.0 - wp.abs(hp - 2.0 * wp.floor(hp / 2.0) - 1.0))
    sector = wp.min(int(wp.floor(hp)), 5)
    out = wp.vec3(c, 0.0, x)
    if sector == 0:
        out = wp.vec3(c, x, 0.0)
    elif sector == 1:
        out = wp.vec3(x, c, 0.0)
    elif sector == 2:
        out = wp.vec3(0.0, c, x)
    elif sector == 3:
        out = wp.vec3(0.0, x, c)
    elif sector == 4:
        out = wp.vec3(x, 0.0, c)
    return out + wp.vec3(mn, mn, mn)


@wp.func
def pack_rgb(rgb: wp.vec3) -> wp.uint32:
    """0xAABBGGRR of an RGB colour in [0, 1] (alpha 255), each channel rounded to the nearest of 0..255."""
    out = wp.uint32(255) << wp.uint32(24)
    for k in range(3):
        v = wp.uint32(wp.floor(wp.clamp(rgb[k], 0.0, 1.0) * 255.0 + 0.5))
        out = out | (v << wp.uint32(8 * k))
    return out


@wp.kernel
def randomize_views(
    env_mask: wp.array[wp.int32],
    base_k: wp.array[wp.vec4],
    scales: wp.array2d[wp.float32],
    focal_range: wp.vec2,
    focal_levels: int,
    nominal_rgb: wp.vec3,
    nominal_packed: wp.uint32,
    target_shapes: wp.array2d[wp.int32],
    nominal_shape_scale: wp.array[wp.vec3],
    # outputs
    intrinsics: wp.array[wp.vec4],
    target_scale: wp.array[wp.float32],
    target_color: wp.array[wp.uint32],
    view_level: wp.array[wp.int32],
    shape_scale: wp.array[wp.vec3],
    shape_color: wp.array[wp.vec3],
):
    """Each selected env's drawn view (an empty mask: every one): intrinsics `base_k[0]` (an array, so that a
    captured graph reads a changed one) with fx, fy times the focal
    factor, the target's size factor and colour (hue turned; the packed nominal where not), the ray set of its focal
    level (0 unless `focal_levels` > 1), and, for each of its world's target shapes (`target_shapes` (N, S); none
    for the rasteriser), Newton's shape scale and colour."""
    env = wp.tid()
    if env_mask.shape[0] > 0:
        if env_mask[env] == 0:
            return
    f = scales[env, 6]
    s = scales[env, 7]
    hue = scales[env, 8]
    k = base_k[0]
    intrinsics[env] = wp.vec4(k[0] * f, k[1] * f, k[2], k[3])
    target_scale[env] = s
    rgb = nominal_rgb
    packed = nominal_packed
    if hue != 0.0:
        rgb = rotate_hue(nominal_rgb, hue)
        packed = pack_rgb(rgb)
    target_color[env] = packed
    level = int(0)
    if focal_levels > 1 and focal_range[1] > focal_range[0]:
        level = int(wp.round((f - focal_range[0]) / (focal_range[1] - focal_range[0]) * float(focal_levels - 1)))
    view_level[env] = level
    for k in range(target_shapes.shape[1]):
        sh = target_shapes[env, k]
        shape_scale[sh] = nominal_shape_scale[k] * s
        shape_color[sh] = rgb


def launch_randomize_views(env_mask, base_k, scales, focal_range, focal_levels, nominal_rgb, nominal_packed,
                           target_shapes, nominal_shape_scale, intrinsics, target_scale, target_color, view_level,
                           shape_scale, shape_color) -> None:
    """Launcher of `randomize_views` (after `randomize_vehicles`, and for every env when the base intrinsics change)."""
    wp.launch(randomize_views, dim=intrinsics.shape[0],
              inputs=[env_mask, base_k, scales, wp.vec2(*focal_range), int(focal_levels),
                      wp.vec3(*nominal_rgb), wp.uint32(nominal_packed), target_shapes, nominal_shape_scale],
              outputs=[intrinsics, target_scale, target_color, view_level, shape_scale, shape_color],
              device=intrinsics.device)
