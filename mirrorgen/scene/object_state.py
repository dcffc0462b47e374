"""``obs/object``: what each slice of robosuite's ``object-state`` means, and its mirror.

robomimic stores robosuite's ``object-state`` (the enabled and active observables of modality
"object", concatenated in the env's order) as ``obs/object``. Its layout is per environment and
is shipped as ``mirrorgen/data/object_layouts.json``, generated (and verified against the
simulator) by ``scripts/gen_object_layouts.py`` from robosuite 1.4.1. No robosuite import here.

Each component has a *kind*; with the plane's reflection ``P(p) = S p + d``, an object's own
mirror symmetry ``C_B = I - 2 m m^T`` (local unit normal ``m`` of its body) and the eef frame's
flip ``C_eef = I - 2 m_eef m_eef^T``, the mirrored scene shows (quaternions xyzw):

``world_position``      p           -> P(p)
``world_quat``          R_F         -> S R_F C_F            q -> (n,0) ⊗ q ⊗ (m_F,0)
``world_displacement``  a - b       -> S (a - b)
``eef_frame_position``  R_e^T (p - p_e)  -> C_eef v
``eef_frame_quat``      R_e^T R_F   -> C_eef R C_F          q -> (m_eef,0) ⊗ q ⊗ (m_F,0)
``frame_position``      R_B^T (p_F - p_B)  -> C_B v     (a point in another frame B: MimicGen's
                        ``robot0_eef_pos_rel_pod``, ``piece_1_pos_rel_base``)
``frame_quat``          R_B^T R_F   -> C_B R C_F            q -> (m_B,0) ⊗ q ⊗ (m_F,0), w >= 0
``hinge_angle``         theta       -> -theta (axis in the body's symmetry plane) / +theta (along m)
``scalar_unchanged``    s           -> s

The eef frame of the relative components is robosuite's ``(robot0_eef_pos, robot0_eef_quat)``:
position of the gripper's grip site, orientation of the *hand body* (``robot0_right_hand``), so
``m_eef`` is the hand body's normal ``R_hand(q_ref)^T n`` — not the grip site's. Derivation:
the mirrored arm has ``R_e* = S R_e C_eef`` and ``p_e* = P(p_e)``, the mirrored object
``R_B* = S R_B C_B`` and ``p_B* = P(p_B)``, hence ``R_e*^T (p* - p_e*) = C_eef R_e^T S S (p - p_e)
= C_eef v`` and ``R_e*^T R_F* = C_eef R_e^T S S R_F C_F = C_eef R C_F``. ``-C`` is the half turn
about its normal, quaternion ``(m, 0)``, so ``C_eef R C_F = (-C_eef) R (-C_F)`` has the quaternion
``(m_eef,0) ⊗ q ⊗ (m_F,0)``; the map is linear (zero quaternions stay zero) and an exact
involution.

A frame ``F`` may be a geom or site of body ``B`` (ToolHang), at ``t`` / ``R_BF`` in the body:
then ``m_F = R_BF^T m``, and if ``t`` is off the body's symmetry plane (``m . t != 0``) the
mirrored object's point is not ``P(p_F)`` but ``P(p_F) - 2 (m.t) S R_F m_F`` (eef frame:
``C_eef v - 2 (m.t) C_eef R m_F``), which needs the same frame's orientation component.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.poses import mirror_pos_quat_xyzw
from mirrorgen.geometry.reflection import Plane
from mirrorgen.geometry.rotations import (quat_xyzw_multiply, quat_xyzw_signs_like, quat_xyzw_to_matrix,
                                 quat_xyzw_w_nonnegative)

__all__ = [
    "KIND_WIDTHS",
    "ObjectComponent",
    "ObjectLayout",
    "known_object_layouts",
    "load_object_layout",
    "layout_from_dict",
    "mirror_object_obs",
    "sensor_quat_bodies",
]

KEY = "obs/object"
LAYOUTS_RESOURCE = "object_layouts.json"
SCHEMA = "mirrorgen.object_layouts/1"

#: Width of each kind's slice.
KIND_WIDTHS: dict[str, int] = {
    "world_position": 3,
    "world_quat": 4,
    "world_displacement": 3,
    "eef_frame_position": 3,
    "eef_frame_quat": 4,
    "frame_position": 3,
    "frame_quat": 4,
    "hinge_angle": 1,
    "scalar_unchanged": 1,
}
_NEED_BODY = {"world_quat", "eef_frame_quat", "hinge_angle"}
#: frame type of the end effector's control frame (the grip site, with the site's own orientation)
EEF_SITE = "eef_site"
_OFFSET_TOL = 1e-9      # metres: |m . t| below this is "on the symmetry plane"
_AXIS_TOL = 1e-6
_LAYOUT_HINT = ("pass --object-layout FILE.json with this env's layout (same schema as "
                "mirrorgen/data/object_layouts.json: {\"components\": [{\"name\", \"start\", \"stop\", "
                "\"kind\", \"body\"}, ...]}), or --drop obs/object")


# --------------------------------------------------------------------------------------------
# The layout
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ObjectComponent:
    """One observable inside ``obs/object``: columns ``[start, stop)``.

    ``body`` is the sim body the component refers to (whose symmetry normal mirroring needs for
    orientations, hinges and off-origin points); ``None`` for displacements (see ``of_points``)
    and derived quantities. ``frame`` is ``(type, name)`` with type body/geom/site/derived;
    ``frame_pos_in_body`` / ``frame_quat_in_body_xyzw`` place a geom or site in its body.
    ``ref_*`` describe the reference frame ``B`` of the ``frame_*`` kinds the same way; a frame
    of type ``eef_site`` is the grip site (position and orientation of the OSC control frame).
    """

    name: str
    start: int
    stop: int
    kind: str
    body: str | None = None
    frame: tuple[str, str] | None = None
    frame_pos_in_body: tuple[float, float, float] | None = None
    frame_quat_in_body_xyzw: tuple[float, float, float, float] | None = None
    joint: str | None = None
    joint_axis: tuple[float, float, float] | None = None
    of: tuple[str, ...] = ()
    of_points: tuple[tuple[str | None, tuple[float, float, float] | None], ...] = ()
    precision: str = "float64"
    ref_body: str | None = None
    ref_frame: tuple[str, str] | None = None
    ref_frame_pos_in_body: tuple[float, float, float] | None = None
    ref_frame_quat_in_body_xyzw: tuple[float, float, float, float] | None = None
    derived_from: str | None = None   # the scene quantity a derived layout matched this slice to

    @property
    def width(self) -> int:
        return self.stop - self.start

    @property
    def slice(self) -> slice:
        return slice(self.start, self.stop)


@dataclass(frozen=True)
class ObjectLayout:
    """The components of one environment's ``obs/object``, in column order."""

    env_name: str
    components: tuple[ObjectComponent, ...]
    source: str = ""
    verified_in_sim: bool = True
    eef: Mapping[str, Any] = field(default_factory=dict)

    @property
    def width(self) -> int:
        return self.components[-1].stop if self.components else 0

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.components)

    def component(self, name: str) -> ObjectComponent:
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(name)

    def bodies_needing_normals(self) -> tuple[str, ...]:
        """Bodies whose local symmetry normal :func:`mirror_object_obs` will ask for."""
        out = []
        for c in self.components:
            if c.kind in _NEED_BODY or (c.frame_pos_in_body is not None and any(c.frame_pos_in_body)):
                out.append(c.body)
            for body, t in c.of_points:
                if t is not None and any(t):
                    out.append(body)
            if c.ref_body is not None:
                out.append(c.ref_body)
        return tuple(sorted({b for b in out if b is not None}))


def _err(msg: str, hint: str | None = None) -> MirrorgenError:
    return MirrorgenError(msg, key=KEY, hint=hint)


def _vec(v, n: int, what: str):
    if v is None:
        return None
    try:
        a = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        raise _err(f"{what} must be a list of {n} numbers, got {v!r}") from None
    if len(a) != n or not all(np.isfinite(a)):
        raise _err(f"{what} must be {n} finite numbers, got {v!r}")
    return a


def _component_from_dict(d: Mapping[str, Any], where: str) -> ObjectComponent:
    if not isinstance(d, Mapping):
        raise _err(f"{where}: each component must be an object, got {type(d).__name__}")
    missing = [k for k in ("name", "start", "stop", "kind") if k not in d]
    if missing:
        raise _err(f"{where}: component {d.get('name', '?')!r} lacks {', '.join(missing)}")
    name = str(d["name"])
    kind = str(d["kind"])
    try:
        start, stop = int(d["start"]), int(d["stop"])
    except (TypeError, ValueError):
        raise _err(f"{where}: component {name!r} start/stop must be integers") from None
    if kind != "unknown" and kind not in KIND_WIDTHS:
        raise _err(f"{where}: component {name!r} has unknown kind {kind!r}; known kinds: "
                   f"{', '.join(sorted(KIND_WIDTHS))}, unknown")
    if kind in KIND_WIDTHS and stop - start != KIND_WIDTHS[kind]:
        raise _err(f"{where}: component {name!r} ({kind}) spans {stop - start} columns, "
                   f"the kind needs {KIND_WIDTHS[kind]}")
    if stop <= start:
        raise _err(f"{where}: component {name!r} has an empty slice [{start}, {stop})")
    body = d.get("body")
    if kind in _NEED_BODY and not body:
        raise _err(f"{where}: component {name!r} ({kind}) needs the name of its body")
    frame = d.get("frame")
    if frame is not None:
        if not isinstance(frame, Mapping) or "type" not in frame or "name" not in frame:
            raise _err(f"{where}: component {name!r} frame must be {{\"type\", \"name\"}}")
        frame = (str(frame["type"]), str(frame["name"]))
    elif body:
        frame = ("body", str(body))
    axis = _vec(d.get("joint_axis"), 3, f"{where}: {name}.joint_axis")
    if kind == "hinge_angle" and axis is None:
        raise _err(f"{where}: component {name!r} (hinge_angle) needs joint_axis (in its body frame)")
    ref = d.get("ref_frame")
    if ref is not None:
        if not isinstance(ref, Mapping) or "type" not in ref or "name" not in ref:
            raise _err(f"{where}: component {name!r} ref_frame must be {{\"type\", \"name\"}}")
        ref = (str(ref["type"]), str(ref["name"]))
    if kind in ("frame_position", "frame_quat") and ref is None:
        raise _err(f"{where}: component {name!r} ({kind}) needs its reference frame (ref_frame, ref_body)")
    of_points = []
    for p in d.get("of_points") or ():
        of_points.append((p.get("body"), _vec(p.get("frame_pos_in_body"), 3, f"{where}: {name}.of_points")))
    return ObjectComponent(
        name=name, start=start, stop=stop, kind=kind, body=str(body) if body else None, frame=frame,
        frame_pos_in_body=_vec(d.get("frame_pos_in_body"), 3, f"{where}: {name}.frame_pos_in_body"),
        frame_quat_in_body_xyzw=_vec(d.get("frame_quat_in_body_xyzw"), 4,
                                     f"{where}: {name}.frame_quat_in_body_xyzw"),
        joint=d.get("joint"), joint_axis=axis, of=tuple(str(x) for x in d.get("of") or ()),
        of_points=tuple(of_points), precision=str(d.get("precision", "float64")),
        ref_body=str(d["ref_body"]) if d.get("ref_body") else None, ref_frame=ref,
        ref_frame_pos_in_body=_vec(d.get("ref_frame_pos_in_body"), 3, f"{where}: {name}.ref_frame_pos_in_body"),
        ref_frame_quat_in_body_xyzw=_vec(d.get("ref_frame_quat_in_body_xyzw"), 4,
                                         f"{where}: {name}.ref_frame_quat_in_body_xyzw"),
        derived_from=str(d["derived_from"]) if d.get("derived_from") else None,
    )


def layout_from_dict(env_name: str, d: Mapping[str, Any], *, source: str = "",
                     verified_in_sim: bool = True) -> ObjectLayout:
    """Validate one env's layout dict (``{"components": [...], "width"?: int}``)."""
    where = source or env_name
    comps = d.get("components") if isinstance(d, Mapping) else None
    if not isinstance(comps, list) or not comps:
        raise _err(f"{where}: a layout needs a non-empty \"components\" list", _LAYOUT_HINT)
    parsed = [_component_from_dict(c, where) for c in comps]
    pos = 0
    names = set()
    for c in parsed:
        if c.start != pos:
            raise _err(f"{where}: component {c.name!r} starts at column {c.start}, expected {pos} "
                       "(components must tile the vector in order)")
        if c.name in names:
            raise _err(f"{where}: component name {c.name!r} appears twice")
        names.add(c.name)
        pos = c.stop
    if "width" in d and int(d["width"]) != pos:
        raise _err(f"{where}: width {d['width']} but the components cover {pos} columns")
    return ObjectLayout(env_name=env_name, components=tuple(parsed), source=source,
                        verified_in_sim=verified_in_sim, eef=dict(d.get("eef") or {}))


def _shipped() -> dict:
    text = resources.files("mirrorgen.data").joinpath(LAYOUTS_RESOURCE).read_text(encoding="utf-8")
    return json.loads(text)


def known_object_layouts() -> list[str]:
    """Environment names with a shipped layout (robosuite envs and MimicGen aliases)."""
    doc = _shipped()
    return sorted(set(doc.get("envs", {})) | set(doc.get("mimicgen_aliases", {})))


def _from_doc(env_name: str, doc: Mapping[str, Any], source: str) -> ObjectLayout | None:
    envs = doc.get("envs") or {}
    if env_name in envs:
        return layout_from_dict(env_name, envs[env_name], source=f"{source}:envs/{env_name}")
    alias = (doc.get("mimicgen_aliases") or {}).get(env_name)
    if alias is not None:
        base = envs.get(alias.get("base"))
        if base is None:
            raise _err(f"{source}: alias {env_name} names unknown base {alias.get('base')!r}")
        comps = [dict(c) for c in base["components"]]
        pos = comps[-1]["stop"]
        for extra in alias.get("append") or ():
            extra = dict(extra)
            w = KIND_WIDTHS.get(extra.get("kind"), 0)
            extra.setdefault("start", pos)
            extra.setdefault("stop", pos + w)
            pos = extra["stop"]
            comps.append(extra)
        d = {"components": comps, "eef": base.get("eef")}
        if "width" in alias:
            d["width"] = alias["width"]
        return layout_from_dict(env_name, d, source=f"{source}:mimicgen_aliases/{env_name} -> {alias['base']}",
                                verified_in_sim=bool(alias.get("verified_in_sim", False)))
    return None


def load_object_layout(env_name: str, path: str | Path | None = None) -> ObjectLayout:
    """The ``obs/object`` layout of ``env_name`` (robomimic ``env_args["env_name"]``).

    Without ``path`` the shipped table is used: robosuite 1.4.1's Lift, Stack, PickPlace (+Milk,
    Bread, Cereal, Can), NutAssembly (+Square, Round), Door, Wipe, ToolHang, and the MimicGen
    variants that keep (or extend) a base task's observables: Stack_D0/D1 -> Stack, Square_D0 ->
    NutAssemblySquare, Square_D1/D2 -> NutAssemblySquare + peg1_pos, NutAssembly_D0, PickPlace_D0.
    ``path`` is a JSON file: either the shipped schema (``{"envs": {name: layout}}``) or one
    layout (``{"components": [...]}``), used whatever the env name.
    """
    if path is not None:
        p = Path(path)
        try:
            doc = json.loads(p.read_text(encoding="utf-8"))
        except OSError as exc:
            raise _err(f"cannot read object layout {p}: {exc.strerror or exc}") from None
        except json.JSONDecodeError as exc:
            raise _err(f"object layout {p} is not valid JSON: {exc}") from None
        if not isinstance(doc, Mapping):
            raise _err(f"object layout {p} must be a JSON object")
        if "components" in doc:
            return layout_from_dict(env_name, doc, source=str(p), verified_in_sim=False)
        lay = _from_doc(env_name, doc, str(p))
        if lay is None:
            have = sorted(set(doc.get("envs") or {}) | set(doc.get("mimicgen_aliases") or {}))
            raise _err(f"object layout {p} has no entry for env {env_name!r} (it has: "
                       f"{', '.join(have) or 'none'})", _LAYOUT_HINT)
        return lay
    doc = _shipped()
    lay = _from_doc(env_name, doc, LAYOUTS_RESOURCE)
    if lay is None:
        unknown = set(doc.get("mimicgen_unknown") or ())
        why = (" (a MimicGen task with its own observables)" if env_name in unknown else
               f" ({doc['excluded'][env_name]})" if env_name in (doc.get("excluded") or {}) else "")
        raise _err(f"the object-state layout of env {env_name!r} is unknown{why}; known: "
                   f"{', '.join(known_object_layouts())}", _LAYOUT_HINT)
    return lay


# --------------------------------------------------------------------------------------------
# Mirroring
# --------------------------------------------------------------------------------------------

def _unit(v, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-12:
        raise _err(f"{what} must be a nonzero 3-vector, got {np.asarray(v).tolist()}")
    return a / np.linalg.norm(a)


def _pure(m: np.ndarray) -> np.ndarray:
    return np.concatenate([m, [0.0]])


def _reflect(v: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``(I - 2 m m^T) v`` over leading dims."""
    return v - 2.0 * (v @ m)[..., None] * m


class _Normals:
    def __init__(self, layout: ObjectLayout, normals, eef, site=None, mirror_images=frozenset()):
        self.layout = layout
        self.normals = dict(normals or {})
        self.mirror_images = frozenset(mirror_images)
        self.eef_raw = eef
        self.site_raw = site

    def of_frame(self, comp: ObjectComponent, frame, body, quat_in_body) -> np.ndarray:
        """Local mirror normal of any frame: the grip site's (``eef_site``) or ``R_BF^T m_B``."""
        if frame is not None and frame[0] == EEF_SITE:
            if self.site_raw is None:
                raise _err(f"component {comp.name} ({comp.kind}) refers to the grip site and needs its tool normal")
            return _unit(self.site_raw, "grip site tool normal")
        m = self.body(comp, body)
        if quat_in_body is not None:
            m = quat_xyzw_to_matrix(np.asarray(quat_in_body)).T @ m
        return m

    def body(self, comp: ObjectComponent, body: str | None = None) -> np.ndarray:
        body = body or comp.body
        if body not in self.normals:
            have = ", ".join(sorted(self.normals)) or "none"
            raise _err(f"component {comp.name} ({comp.kind}) needs the mirror symmetry of body "
                       f"{body!r}, which is not among the object normals ({have})",
                       "the body may be chiral or not a free object; --drop obs/object if it cannot be mirrored")
        return _unit(self.normals[body], f"object normal of {body}")

    def frame(self, comp: ObjectComponent) -> np.ndarray:
        """``m_F = R_BF^T m`` for the component's frame."""
        m = self.body(comp)
        if comp.frame_quat_in_body_xyzw is not None:
            r_bf = quat_xyzw_to_matrix(np.asarray(comp.frame_quat_in_body_xyzw))
            m = r_bf.T @ m
        return m

    def eef(self, comp: ObjectComponent) -> np.ndarray:
        if self.eef_raw is None:
            raise _err(f"component {comp.name} ({comp.kind}) is in the eef frame and needs "
                       "eef_tool_normal (the hand body's normal, frame of robot0_eef_quat)")
        return _unit(self.eef_raw, "eef_tool_normal")

    def offset(self, comp: ObjectComponent, body: str | None, t) -> float:
        """``m . t`` for a point at ``t`` in its body (0 for body origins and derived points)."""
        if t is None or not any(t) or body in self.mirror_images:  # a mirror image: every point reflects
            return 0.0
        if body is None:
            raise _err(f"component {comp.name}: an off-origin point needs its body")
        return float(self.body(comp, body) @ np.asarray(t))


def _paired(layout: ObjectLayout, comp: ObjectComponent, kind: str) -> ObjectComponent:
    for c in layout.components:
        if c.kind == kind and c.frame == comp.frame and c.body == comp.body:
            return c
    raise _err(f"component {comp.name}: its point lies off the symmetry plane of body {comp.body!r}, "
               f"so its mirror needs the frame's orientation ({kind}), which the layout lacks")


def _sensor_sign(c: ObjectComponent, q: np.ndarray, sensor_quats_xyzw) -> np.ndarray:
    """``q`` with the sign robosuite's observable for component ``c`` reports."""
    if c.precision == "float32":
        return quat_xyzw_w_nonnegative(q)
    ref = (sensor_quats_xyzw or {}).get(c.name)
    if ref is None:
        return q
    if q.ndim != 2:
        raise _err(f"component {c.name}: sensor signs need (T, 4) rows, got {q.shape}")
    return quat_xyzw_signs_like(q, ref)


def sensor_quat_bodies(layout: ObjectLayout) -> dict[str, str]:
    """Component name -> body, for the quaternion components robosuite reads from a body's
    MuJoCo ``xquat`` (float64 ``world_quat`` of a body frame): their sign is the state's."""
    return {c.name: c.frame[1] for c in layout.components
            if c.kind == "world_quat" and c.precision != "float32" and c.frame and c.frame[0] == "body"}


def _world_position(c, v, x, layout, plane, nm):
    res = plane.reflect_points(v)
    mt = nm.offset(c, c.body, c.frame_pos_in_body)
    if abs(mt) > _OFFSET_TOL:
        q = x[..., _paired(layout, c, "world_quat").slice]
        rf_mf = quat_xyzw_to_matrix(q) @ nm.frame(c)
        res = res - 2.0 * mt * (rf_mf @ plane.linear.T)
    return res


def _world_quat(c, v, x, layout, plane, nm):
    return mirror_pos_quat_xyzw(np.zeros(v.shape[:-1] + (3,)), v, plane, nm.frame(c))[1]


def _world_displacement(c, v, x, layout, plane, nm):
    for body, t in c.of_points:
        if abs(nm.offset(c, body, t)) > _OFFSET_TOL:
            raise _err(f"component {c.name}: a term is a point off the symmetry plane of body "
                       f"{body!r}; its mirrored difference needs that body's orientation, "
                       "which the displacement does not carry")
    return plane.reflect_vectors(v)


def _eef_frame_position(c, v, x, layout, plane, nm):
    me = nm.eef(c)
    res = _reflect(v, me)
    mt = nm.offset(c, c.body, c.frame_pos_in_body)
    if abs(mt) > _OFFSET_TOL:
        q = x[..., _paired(layout, c, "eef_frame_quat").slice]
        r_mf = quat_xyzw_to_matrix(q) @ nm.frame(c)
        res = res - 2.0 * mt * _reflect(r_mf, me)
    return res


def _eef_frame_quat(c, v, x, layout, plane, nm):
    return quat_xyzw_multiply(quat_xyzw_multiply(_pure(nm.eef(c)), v), _pure(nm.frame(c)))


def _hinge_angle(c, v, x, layout, plane, nm):
    if c.body in nm.mirror_images:  # its joint axes are reflected in model_file, values kept
        return v.copy()
    m = nm.body(c)
    a = _unit(c.joint_axis, f"{c.name}.joint_axis")
    along = abs(float(m @ a))
    if along < _AXIS_TOL:
        return -v
    if abs(along - 1.0) < _AXIS_TOL:
        return v.copy()
    raise _err(f"component {c.name}: hinge axis {a.tolist()} of body {c.body} is neither in "
               f"nor normal to the body's symmetry plane (normal {m.tolist()})")


def _scalar_unchanged(c, v, x, layout, plane, nm):
    return v.copy()


def _on_planes(c, nm) -> None:
    """The ``frame_*`` kinds need both frames' origins on their bodies' symmetry planes."""
    for body, t, frame in ((c.body, c.frame_pos_in_body, c.frame), (c.ref_body, c.ref_frame_pos_in_body, c.ref_frame)):
        if frame is not None and frame[0] != EEF_SITE and abs(nm.offset(c, body, t)) > _OFFSET_TOL:
            raise _err(f"component {c.name}: frame {frame[1]!r} lies off the symmetry plane of body {body!r}; "
                       "its mirror in another frame is not a function of this component alone")


def _frame_position(c, v, x, layout, plane, nm):
    _on_planes(c, nm)
    return _reflect(v, nm.of_frame(c, c.ref_frame, c.ref_body, c.ref_frame_quat_in_body_xyzw))


def _frame_quat(c, v, x, layout, plane, nm):
    _on_planes(c, nm)
    m_ref = nm.of_frame(c, c.ref_frame, c.ref_body, c.ref_frame_quat_in_body_xyzw)
    m_f = nm.of_frame(c, c.frame, c.body, c.frame_quat_in_body_xyzw)
    return quat_xyzw_multiply(quat_xyzw_multiply(_pure(m_ref), v), _pure(m_f))


#: component kind -> how it mirrors: ``rule(component, values, whole rows, layout, plane, normals)``
COMPONENT_RULES = {
    "world_position": _world_position, "world_quat": _world_quat, "world_displacement": _world_displacement,
    "eef_frame_position": _eef_frame_position, "eef_frame_quat": _eef_frame_quat, "hinge_angle": _hinge_angle,
    "scalar_unchanged": _scalar_unchanged, "frame_position": _frame_position, "frame_quat": _frame_quat,
}


def _object_rows(obj, layout: ObjectLayout, plane: Plane) -> tuple[np.ndarray, np.ndarray]:
    """The input array and its float64 copy, checked against the layout."""
    if not isinstance(layout, ObjectLayout):
        raise _err(f"layout must be an ObjectLayout, got {type(layout).__name__}")
    if not isinstance(plane, Plane):
        raise _err(f"plane must be a mirrorgen.geometry.reflection.Plane, got {type(plane).__name__}")
    x_in = np.asarray(obj)
    if x_in.ndim < 1:
        raise _err("obs/object must be an array (T, D)")
    if x_in.shape[-1] != layout.width:
        raise _err(f"obs/object has {x_in.shape[-1]} columns but the {layout.env_name} layout has "
                   f"{layout.width} ({', '.join(f'{c.name}:{c.width}' for c in layout.components)})",
                   _LAYOUT_HINT)
    try:
        x = x_in.astype(np.float64)
    except (TypeError, ValueError):
        raise _err(f"obs/object must be numeric, got dtype {x_in.dtype}") from None
    if not np.all(np.isfinite(x)):
        raise _err("obs/object contains non-finite values (nan or inf)")
    return x_in, x


def mirror_object_obs(obj, layout: ObjectLayout, plane: Plane, *,
                      object_normals: Mapping[str, Any] | None = None,
                      eef_tool_normal=None,
                      sensor_quats_xyzw: Mapping[str, Any] | None = None,
                      eef_site_normal=None, mirror_image_bodies=frozenset()) -> np.ndarray:
    """Mirror ``obs/object`` rows ``(T, D)`` (or any ``(..., D)``) component by component
    (:data:`COMPONENT_RULES`).

    ``object_normals`` maps body name -> local unit normal ``m`` of that object's mirror
    symmetry (``C_B = I - 2 m m^T``); ``eef_tool_normal`` is ``m_eef`` of the eef frame of the
    relative components, i.e. of ``robot0_eef_quat``'s hand body (``R_hand(q_ref)^T n``).

    Quaternion components get the sign robosuite's sensor would report for the twin:
    ``precision == "float32"`` components come from ``transform_utils.mat2quat`` (``w >= 0``);
    the others read MuJoCo's ``xquat``, whose sign only the twin's state decides, so
    ``sensor_quats_xyzw`` maps such a component's name to ``(T, 4)`` quaternions of the same
    rotations with that sign (NaN rows: unknown, continue the previous row's sign). Without
    it the formula's sign is kept. ``eef_site_normal`` is the grip site's own ``m`` (frames of
    type ``eef_site``). ``mirror_image_bodies`` are the bodies the twin's ``model_file`` holds
    as mirror images (:mod:`mirrorgen.scene.mirror_image`): every point of them maps to its
    reflection, and their joint values are unchanged. Returns a new array of the input's float
    dtype.
    """
    x_in, x = _object_rows(obj, layout, plane)
    nm = _Normals(layout, object_normals, eef_tool_normal, eef_site_normal, mirror_image_bodies)
    out = np.empty_like(x)
    for c in layout.components:
        rule = COMPONENT_RULES.get(c.kind)
        if rule is None:
            raise _err(f"component {c.name} has kind {c.kind!r}: mirrorgen does not know how it mirrors",
                       "pass --object-layout with a kind for it, or --drop obs/object")
        res = rule(c, x[..., c.slice], x, layout, plane, nm)
        if c.kind in ("world_quat", "eef_frame_quat", "frame_quat"):
            res = _sensor_sign(c, res, sensor_quats_xyzw)
        out[..., c.slice] = res
    if np.issubdtype(x_in.dtype, np.floating):
        return out.astype(x_in.dtype, copy=False)
    return out
