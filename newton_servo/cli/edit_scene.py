"""`scripts/edit_scene.py`: create the default scene, show a scene's parameters, edit them.

    edit_scene.py create [PATH] [--force]
    edit_scene.py show PATH [--json]
    edit_scene.py set PATH KEY=VALUE ... [--out NEW]
    edit_scene.py add-distractor PATH --name N [--shape box|sphere] [--size M] [--position X,Y,Z] [--color C|target]
                  [--motion MODE [--freq HZ] [--amplitude M]] [--out NEW]
    edit_scene.py remove-distractor PATH --name N [--out NEW]
    edit_scene.py clutter PATH --count N [--seed S] [--out NEW]

A distractor with --motion is a kinematic body that keeps, in every episode, its offset from the target's reset
position (its --position minus the scene's target position) and moves from there as the mode says (static, lateral,
helix, jump, evasive; `static` holds the offset). `clutter` adds N random static boxes and spheres of non-target
colours behind and beside the target's region (`newton_servo.sim.distractors.make_clutter`).

Keys for `set`: target.color, target.size (radius, or half edge of a box), target.shape, target.position,
camera.focal_length, camera.resolution (WxH), camera.pitch (degrees, up positive), vehicle.mass,
vehicle.thrust_to_weight, vehicle.inertia (Ixx,Iyy,Izz), vehicle.arm_length (centre to rotor axis, m),
vehicle.torque_to_thrust (yaw moment per newton of rotor thrust, m), vehicle.motor_tau_rise and
vehicle.motor_tau_fall (motor time constants, s; a scene without them has a Crazyflie 2.x's). Every edit is
checked (our prims, Newton's importer) before the file is written; a bad value leaves the files as they were.
"""

from __future__ import annotations

import json
import pathlib

from newton_servo.cli import ArgumentParser, existing_file, non_negative_float, non_negative_int, positive_int, run_main
from newton_servo.config import DEFAULT_SCENE, MotionMode, choices
from newton_servo.sim.distractors import make_clutter
from newton_servo.sim.scene import DistractorSpec, SceneError, SceneSpec, author_scene
from newton_servo.sim.scene_edit import (
    EDITABLE,
    add_distractor,
    apply_edit,
    edit_scene,
    parse_color,
    parse_positive,
    parse_vector,
    remove_distractor,
    scene_parameters,
)


def usd_out(text: str | None) -> str | None:
    if text is not None and pathlib.Path(text).suffix not in (".usda", ".usd", ".usdc"):
        raise SceneError(f"--out {text}: a scene file must end in .usda, .usd or .usdc")
    if text is not None and not pathlib.Path(text).resolve().parent.is_dir():
        raise SceneError(f"--out {text}: directory {pathlib.Path(text).parent} does not exist")
    return text


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="edit_scene.py", description="Create, show and edit newton-servo USD scenes.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=ArgumentParser)
    c = sub.add_parser("create", help="write the default scene")
    c.add_argument("path", nargs="?", default=str(DEFAULT_SCENE))
    c.add_argument("--force", action="store_true", help="replace an existing file")
    s = sub.add_parser("show", help="print a scene's parameters")
    s.add_argument("path", type=existing_file)
    s.add_argument("--json", action="store_true")
    e = sub.add_parser("set", help="edit parameters: KEY=VALUE ...")
    e.add_argument("path", type=existing_file)
    e.add_argument("edits", nargs="+", metavar="KEY=VALUE", help=f"keys: {', '.join(EDITABLE)}")
    e.add_argument("--out", help="write the edited scene here instead of in place")
    a = sub.add_parser("add-distractor", help="add a static coloured shape")
    a.add_argument("path", type=existing_file)
    a.add_argument("--name", required=True)
    a.add_argument("--shape", default="box", choices=["box", "sphere"])
    a.add_argument("--size", default="0.3", help="edge of a box or radius of a sphere [m]")
    a.add_argument("--position", default="3,0.6,1.5", help="x,y,z [m]")
    a.add_argument("--color", default="red", help="a colour name, #rrggbb, r,g,b in [0, 1], or 'target': the scene's "
                   "target colour (a same-colour decoy)")
    a.add_argument("--motion", choices=choices(MotionMode),
                   help="a moving distractor: its motion mode (default: a static shape)")
    a.add_argument("--freq", type=non_negative_float, default=0.25, help="a lateral or helix path's frequency [Hz] (default 0.25)")
    a.add_argument("--amplitude", type=non_negative_float, default=0.6, help="a lateral or helix path's amplitude [m] (default 0.6)")
    a.add_argument("--out")
    k = sub.add_parser("clutter", help="add random boxes and spheres of non-target colours")
    k.add_argument("path", type=existing_file)
    k.add_argument("--count", required=True, type=positive_int)
    k.add_argument("--seed", type=non_negative_int, default=0)
    k.add_argument("--out")
    r = sub.add_parser("remove-distractor", help="remove a distractor by name")
    r.add_argument("path", type=existing_file)
    r.add_argument("--name", required=True)
    r.add_argument("--out")
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "create":
        path = pathlib.Path(args.path)
        usd_out(str(path))
        if path.exists() and not args.force:
            raise SceneError(f"{path} exists; pass --force to replace it")
        author_scene(SceneSpec(), path)
        print(f"wrote the default scene to {path}")
    elif args.command == "show":
        params = scene_parameters(args.path)
        print(json.dumps(params, indent=2) if args.json else format_parameters(params))
    elif args.command == "set":
        pairs = []
        for item in args.edits:
            key, sep, value = item.partition("=")
            if not sep:
                raise SceneError(f"edits are KEY=VALUE, got '{item}'")
            if key not in EDITABLE:
                raise SceneError(f"cannot edit '{key}' (editable: {', '.join(EDITABLE)})")
            pairs.append((key, value))
        out = edit_scene(args.path, lambda st: [apply_edit(st, k, v) for k, v in pairs], usd_out(args.out))
        print(f"wrote {out}: " + ", ".join(f"{k}={v}" for k, v in pairs))
    elif args.command == "add-distractor":
        d = DistractorSpec(name=args.name, shape=args.shape, size_m=parse_positive(args.size, "--size"),
                           position_m=parse_vector(args.position, 3, "--position"),
                           color=tuple(scene_parameters(args.path)["target"]["color"]) if args.color == "target"
                           else parse_color(args.color), motion=args.motion,
                           motion_freq_hz=args.freq, amplitude_m=args.amplitude)
        out = edit_scene(args.path, lambda st: add_distractor(st, d), usd_out(args.out))
        moving = f", moving: {d.motion}" if d.motion else ""
        print(f"wrote {out}: added distractor {d.name} ({d.shape}, {d.size_m} m, colour {args.color}{moving})")
    elif args.command == "clutter":
        params = scene_parameters(args.path)
        taken = {d["name"] for d in params["distractors"]}
        prefix, k = "clutter", 1
        while any(n.startswith(f"{prefix}_") for n in taken):  # a later batch: clutter2_000, ...
            k += 1
            prefix = f"clutter{k}"
        items = make_clutter(args.count, args.seed, params["target"]["color"], prefix=prefix)
        out = edit_scene(args.path, lambda st: [add_distractor(st, d) for d in items], usd_out(args.out))
        print(f"wrote {out}: added {len(items)} clutter objects ({prefix}_000..., seed {args.seed})")
    elif args.command == "remove-distractor":
        out = edit_scene(args.path, lambda st: remove_distractor(st, args.name), usd_out(args.out))
        print(f"wrote {out}: removed distractor {args.name}")
    return 0


def format_parameters(p: dict) -> str:
    v, c, t = p["vehicle"], p["camera"], p["target"]
    lines = [
        p["file"],
        f"  vehicle: mass {v['mass_kg']:.6g} kg, inertia ({', '.join(f'{x:.4g}' for x in v['inertia_kg_m2'])}) kg m^2, "
        f"thrust-to-weight {v['thrust_to_weight']:.6g}",
        f"  rotors: arm {v['arm_length_m']:.6g} m, torque-to-thrust {v['torque_to_thrust_m']:.6g} m, motor time "
        f"constants rise {v['tau_rise_s']:.6g} s, fall {v['tau_fall_s']:.6g} s"
        + (f" (Crazyflie defaults, not in the file: {', '.join(v['rotor_defaults'])})" if v["rotor_defaults"] else ""),
        f"  camera: focal length {c['focal_length_mm']:g} mm, apertures {c['horizontal_aperture_mm']:g} x "
        f"{c['vertical_aperture_mm']:g} mm, {c['resolution_px'][0]}x{c['resolution_px'][1]} px, pitch {c['pitch_deg']:g} deg",
        f"  target: {t['shape']} of size {t['size_m']:g} m, colour {tuple(round(x, 3) for x in t['color'])}, "
        f"at {tuple(round(x, 3) for x in t['position_m'])} m",
    ]
    for d in p["distractors"]:
        lines.append(f"  distractor {d['name']}: {d['shape']} of size {d['size_m']:g} m, colour "
                     f"{tuple(round(x, 3) for x in d['color'])}, at {tuple(round(x, 3) for x in d['position_m'])} m"
                     + (f", moving: {d['motion']} ({d['motion_freq_hz']:g} Hz, {d['amplitude_m']:g} m)"
                        if "motion" in d else ""))
    return "\n".join(lines)


def entry() -> int:
    return run_main(main)
