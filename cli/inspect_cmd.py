"""`mirrorgen inspect`: what is in a dataset, and what `mirror` would do with it."""
from __future__ import annotations

import click
import numpy as np

from mirrorgen.cli.common import import_mujoco_without_rendering, emit_json, mirror_settings_options, report_options, setup_logging
from mirrorgen.errors import MirrorgenError


@click.command("inspect")
@click.argument("path", type=click.Path(dir_okay=False))
@mirror_settings_options
@click.option("--centre", metavar="CAMERA", help="Dry-run with mirror's --centre CAMERA.")
@click.option("--recentre", is_flag=True, help="Dry-run with mirror's --recentre (its reference is shown anyway).")
@click.option("--check-all", is_flag=True, help="Dry-run the mirror on every demo, not only the first.")
@click.option("--strict", is_flag=True, help="Exit 1 if mirror would fail (any problem of severity error).")
@report_options("Print everything as JSON on stdout.")
def inspect_command(path, normal, point, camera, rules, drop, object_layout, arm, centre, recentre, check_all, strict,
                    as_json, verbose, quiet):
    """Show what is in PATH (robomimic/MimicGen HDF5) and what `mirror` would do with it.

    Demos and lengths, every key with its shape, dtype and mirror rule, controller and action
    space, robosuite version recorded vs installed, the plane and camera check, Q and the
    --recentre reference pose, and the problems mirror would hit (a dry run of the mirror on
    the first demo, every demo with --check-all; nothing is written). Takes mirror's
    --rule/--drop/--camera/--normal/--point, and mirrorgen.toml's [mirror] settings.

    \b
    Example:
      mirrorgen inspect demo.hdf5
      mirrorgen inspect demo.hdf5 --rule obs/my_key=world_point --check-all
      mirrorgen inspect demo.hdf5 --json | jq .problems
    """
    import_mujoco_without_rendering()
    from mirrorgen.cli.mirror_cmd import parse_vector
    from mirrorgen.commands.inspect import inspect_dataset
    from mirrorgen.commands.twin import MirrorOptions

    setup_logging(verbose, quiet)
    options = MirrorOptions(normal=parse_vector(normal, "--normal"), point=parse_vector(point, "--point"),
                            camera=camera, rules=tuple(rules), drop=tuple(drop), object_layout=object_layout,
                            recentre=recentre, centre=centre, arm=arm)
    info = inspect_dataset(path, options, check_all=check_all, progress=not quiet)
    if as_json:
        emit_json(info)
    else:
        click.echo("\n".join(render(info, verbose)))
    if strict and not info["would_mirror"]:
        first = next(p for p in info["problems"] if p["severity"] == "error")
        n = sum(p["severity"] == "error" for p in info["problems"])
        raise MirrorgenError(f"mirror would fail: {first['message']}" + (f" (+{n - 1} more)" if n > 1 else ""))


# ---------------------------------------------------------------------------------------------
# the table
# ---------------------------------------------------------------------------------------------
def _num(x: float, digits: int = 4) -> str:
    s = f"{x:.{digits}f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _vec(v, digits: int = 4) -> str:
    return "(" + ", ".join(_num(float(x), digits) for x in v) + ")"


def _range(lo, hi) -> str:
    if lo is None and hi is None:
        return "-"
    try:
        lo_a, hi_a = np.atleast_1d(np.asarray(lo, float)), np.atleast_1d(np.asarray(hi, float))
    except (TypeError, ValueError):  # not numbers: show what the file says
        return f"{lo!r} .. {hi!r}"
    if lo_a.shape == hi_a.shape and np.allclose(lo_a, -hi_a):
        return "+-" + (_num(hi_a[0]) if np.allclose(hi_a, hi_a[0]) else _vec(hi_a))
    return f"{_vec(lo_a) if lo_a.size > 1 else _num(lo_a[0])} .. {_vec(hi_a) if hi_a.size > 1 else _num(hi_a[0])}"


def _section(title: str, rows: list[tuple[str, str]]) -> list[str]:
    width = max(len(k) for k, _ in rows)
    return ["", title] + [f"  {k:<{width}}  {v}" for k, v in rows]


def _matrix_rows(name: str, m) -> list[tuple[str, str]]:
    return [(name if i == 0 else "", "[" + "  ".join(f"{float(x):+.4f}" for x in row) + "]")
            for i, row in enumerate(m)]


def _dataset_section(info: dict, verbose: int = 0) -> list[str]:
    """Demos, masks, cameras, who wrote the file, robosuite versions."""
    lines: list[str] = []
    lengths = (f"{info['demos']} ({info['samples']} samples; length {info['length_min']}..{info['length_max']}, "
               f"mean {info['length_mean']:.1f})")
    lines += _section("dataset", [
        ("environment", str(info["env_name"])),
        ("demos", lengths),
        ("masks", ", ".join(f"{k} ({v})" for k, v in info["masks"].items()) or "none"),
        ("cameras", ", ".join(info["cameras"]) or "none"),
        *([("written by", f"mirrorgen {m.get('mirrorgen_version') or '?'}: {m['kind']}"
                          + (f" of {m['source_file']}" if m.get("source_file") else "")
                          + (f", {m['created']}" if m.get("created") else ""))] if (m := info["mirrorgen"]) else []),
        ("robosuite", f"recorded {info['robosuite_recorded'] or 'unknown'}"
                      + (f" ({info['robosuite_recorded_from']})" if info["robosuite_recorded_from"] else "")
                      + f", installed {info['robosuite_installed'] or 'not installed'}"),
    ])
    return lines


def _controller_section(info: dict, verbose: int = 0) -> list[str]:
    """The controller and how its actions mirror."""
    lines: list[str] = []
    c, space = info["controller"], info["action_space"]
    rows = [("controller", f"{c.get('type', 'OSC_POSE (default)')}, "
                           f"{'delta' if c.get('control_delta', True) else 'absolute'}")]
    if "input_min" in c or "input_max" in c:
        rows.append(("input range", _range(c.get("input_min"), c.get("input_max"))))
    if "output_min" in c or "output_max" in c:
        rows.append(("output range", _range(c.get("output_min"), c.get("output_max"))))
    if "kp" in c:
        rows.append(("gains", f"kp {c['kp']}, damping ratio {c.get('damping_ratio', '-')}, "
                              f"impedance {c.get('impedance_mode', '-')}"))
    if space:
        rows.append(("action space", f"{space['name']}: {space['width'] or '?'}-D {space['layout']}"))
        rows.append(("mirrored as", space["mirror"]))
    else:
        rows.append(("action space", "not supported (see problems)"))
    lines += _section("controller and actions", rows)
    return lines


def _scene_section(info: dict, verbose: int = 0) -> list[str]:
    """The plane, the camera check, the robot and the objects."""
    lines: list[str] = []
    scene = info["scene"]
    if scene is None:
        return lines
    cam = scene["camera"]
    if cam.get("status") in ("agrees", "disagrees"):
        cam_text = (f"{cam['camera']}: {cam['status']} with the plane ({cam['angle_deg']:.2f} deg, "
                    f"{cam['distance_mm']:.1f} mm at the gripper)")
    else:
        cam_text = f"{cam.get('camera')}: {cam.get('status')}"
    robot = scene["robot"]
    objs = ", ".join(f"{o['body']}{' (mirror image)' if o.get('mirror_image') else ''}"
                     for o in scene["objects"]) or "none"
    rows = [("plane", f"normal {_vec(scene['plane']['normal'])}, point {_vec(scene['plane']['point'])} m"),
            ("plane from", scene["plane"]["from"]),
            *([("arms", "exchanged: the twin's robot0 is the reflection of robot1, and robot1 of robot0"
                if scene["two_arm"]["exchanges_arms"] else "each mirrored about itself")]
              if scene.get("two_arm") else []),
            ("camera", cam_text),
            ("robot", f"{robot['name'] or '?'}: {len(robot['arm_joints'])} arm joints, "
                      + {"ik": "twin joints from IK (no joint-space mirror)",
                         "mirror_image": "the twin's robot is its mirror image (--arm mirror-image), joint values kept"
                         }.get(robot.get("arm_mirror"), f"signs {robot['joint_signs']}")
                      + (f"; gripper {len(robot['gripper'])} joints, " + (
                          "part of the robot's mirror image, joints unchanged" if robot.get("arm_mirror") == "mirror_image"
                          else "no joint mirror map: the hand is a mirror image, joints unchanged"
                          if robot.get("gripper_mirror_image") else
                          f"partners {robot['gripper_partners']}, signs {robot['gripper_signs']}")
                         if robot.get("gripper") else "")),
            ("q_ref", _vec(robot["q_ref"])),
            ("objects", objs)]
    if scene["fixed_bodies"]:
        rows.append(("fixed bodies", ", ".join(scene["fixed_bodies"]) + " (reflected in model_file)"))
    if scene.get("two_arm"):
        cams = scene["two_arm"].get("camera_partners") or {}
        rows.append(("camera partners", ", ".join(f"{c} <- {p or 'none (its images are refused)'}"
                                                   for c, p in cams.items()) or "none"))
        held = scene["two_arm"].get("held_bodies") or {}
        if held:
            rows.append(("held bodies", ", ".join(
                f"{b} ({h['held_by']}'s hand" + ("" if h["twin_held_by"] == h["held_by"] else
                                                  f"; the twin's {h['twin_held_by']}'s") + ")"
                for b, h in held.items()) + ": fixed in the twin's model_file where their mirror images are"))
    for i, b in enumerate(scene.get("mirror_images", [])):
        rows.append(("mirror images" if i == 0 else "", f"{b['body']} ({b['kind']}, {b['reason']}): replaced by "
                                                         "its mirror image in the twin's model_file"))
    for i, w in enumerate(scene["warnings"]):  # facts of the robot, not of this file (see the dry run)
        rows.append(("notes" if i == 0 else "", w))
    lines += _section("mirror plane and camera (as mirror would use them)", rows)
    return lines


def _reference_section(info: dict, verbose: int = 0) -> list[str]:
    """The ``--recentre`` reference frame."""
    lines: list[str] = []
    ref = info["recentre_reference"]
    if ref and "unavailable" not in ref:
        q, o = ref["Q"], ref["orientation"]
        rows = _matrix_rows("Q", q["matrix"])
        rows += [("Q quat xyzw", _vec(q["quat_xyzw"])),
                 ("Q axis-angle", f"{q['angle_deg']:.3f} deg about {_vec(q['axis'])}"),
                 ("position", f"{_vec(ref['position_mm'], 2)} mm"),
                 ("orientation", f"quat xyzw {_vec(o['quat_xyzw'])}, {o['angle_deg']:.3f} deg about "
                                 f"{_vec(o['axis'])}")]
        lines += _section("--recentre reference (grip site, aligned by Q)", rows)
    elif ref:
        lines += _section("--recentre reference", [("unavailable", ref["unavailable"])])
    return lines


def _keys_section(info: dict, verbose: int = 0) -> list[str]:
    """Every key with its shape, dtype and role."""
    lines: list[str] = []
    keys = info["keys"]
    lines += ["", "keys (first demo) and the mirror rule each gets:"]
    kw = max(len(k["path"]) for k in keys)
    sw = max(len(str(tuple(k["shape"]))) for k in keys)
    dw = max(len(k["dtype"]) for k in keys)
    rw = max(len(k["role"] or "NO RULE") for k in keys)
    for k in keys:
        role = k["role"] or "NO RULE"
        src = f" [{k['rule_source']}]" if k["rule_source"] in ("--rule", "--drop") else ""
        rule = f"  {k['rule']}" if verbose and k["role"] else ""
        lines.append(f"  {k['path']:<{kw}}  {str(tuple(k['shape'])):<{sw}}  {k['dtype']:<{dw}}  {role:<{rw}}"
                     f"{src}{rule}".rstrip())
    return lines


def _layouts_section(info: dict, verbose: int = 0) -> list[str]:
    """What each slice of obs/object and of each derived key is (the layout mirror uses)."""
    lines: list[str] = []
    for key, lay in (info.get("layouts") or {}).items():
        lines += ["", f"{key}: layout {lay['source']}"]
        for c in lay["components"]:
            what = c["is"] or (f"{c['kind']} of {c['body']}" if c["body"] else c["kind"])
            lines.append(f"  [{c['slice'][0]:>3}:{c['slice'][1]:<3}] {c['kind']:<18}  {what}")
    return lines


def _dry_run_section(info: dict, verbose: int = 0) -> list[str]:
    """What the dry run of the mirror found."""
    lines: list[str] = []
    dry = info["dry_run"]
    rows = [("dry run", "not run: mirror's plan of the file failed (see the errors below)")]
    if dry["demos"]:
        ok = len(dry["demos"]) - len(dry["failed"])
        text = (f"{ok} of {len(dry['demos'])} demos mirrored in memory without error"
                + ("" if len(dry["demos"]) == info["demos"] else
                   f" (the first of {info['demos']}; --check-all for every demo)"))
        rows = [("dry run", text)]
        if dry["slack_min_rad"] is not None:
            rows.append(("joint slack", f"min {dry['slack_min_rad']:.3f} rad inside the mirror-safe range "
                                        f"({dry['slack_joint']}, demo {dry['slack_demo']})"))
    lines += _section("mirror dry run", rows)
    return lines


def _problems_section(info: dict, verbose: int = 0) -> list[str]:
    """The problems and the verdict."""
    lines: list[str] = []
    problems = info["problems"]
    lines += ["", f"problems ({len(problems)}):" if problems else "problems: none"]
    for p in problems:
        lines.append(f"  {p['severity']:<7}  {p['message']}")
    lines.append("")
    lines.append("mirror would " + ("run" if info["would_mirror"] else "fail (see the errors above)"))
    return lines


def render(info: dict, verbose: int = 0) -> list[str]:
    """Readable sections with aligned columns (``verbose``: each rule's meaning too)."""
    lines = [f"{info['file']} ({info['size_bytes'] / 1e6:.1f} MB)"]
    for section in (_dataset_section, _controller_section, _scene_section, _reference_section, _keys_section,
                    _layouts_section, _dry_run_section, _problems_section):
        lines += section(info, verbose)
    return lines
