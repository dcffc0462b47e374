"""The mirror image of a body subtree, written into the MJCF text (mirror-image objects).

An object with no verified mirror symmetry (mesh geoms, or primitives with no symmetry axis)
or with joints inside it (Door's hinge and latch) has no pose that reproduces its reflection:
the twin's scene gets its mirror image instead. Each body ``B`` of the subtree gets a
body-frame reflection ``C_B = I - 2 m_B m_B^T``; the twin's body frame is ``P X_B C_B`` (a
proper rotation, as for symmetric objects), so a point ``y`` of ``B``'s frame, at ``X_B y``
in the world, has its reflection ``P X_B y = (P X_B C_B)(C_B y)``: every point of ``B`` is
written as ``C_B y``. Per element, ``p`` and ``R`` its position and orientation in its body:

* child body: pos ``C p``, orientation kept; its own reflection is then ``m' = R^T m``
  (``C R = R C'``), exact, not necessarily a coordinate axis;
* site: pos ``C p``, orientation kept (its frame is reflected by ``R^T C R``, the same rule);
  sites carry frames, no physics;
* geom: pos ``C p``, orientation ``C R C_g``, where ``C_g`` reflects the geom-frame coordinate
  axis nearest ``R^T m``: every primitive shape is symmetric under those, so the written
  geom occupies exactly ``C`` times the original. A mesh geom has ``C_g`` applied to its
  mesh: the ``<mesh>`` asset's ``scale`` with that axis negated (MuJoCo re-centres a mesh at
  its inertial frame and composes the geom's pose with it, so the vertices in the body frame
  are ``C (p + R v)`` whatever that frame is; ``tests/test_mirror_image.py`` checks the
  vertices). Mass and inertia are those of the reflected shape;
* inertial: pos ``C p``, orientation ``C R C_i`` (coordinate ``C_i``: the diagonal inertia is
  unchanged), ``fullinertia`` ``C I C``; without one MuJoCo recomputes it from the geoms;
* hinge joint: anchor ``C p``, axis ``-C a`` (``M R(a, θ) M = R(-M a, θ)`` for a reflection
  ``M``); slide joint: anchor ``C p``, axis ``C a``. Ranges, values and velocities are
  unchanged, so a task's checks on joint values (Door: hinge > 0.3) hold in the twin;
* camera (fixed mode): pos ``C p``, orientation ``C R C_x``, ``C_x`` the reflection of its image
  x-axis: a camera has no reflected frame, and from ``P X C_x`` it sees the reflected world as
  the horizontally flipped image of what it saw (a robot's eye-in-hand camera);
* a body whose normal is chosen (``chosen``, e.g. a robot's hand, whose frame must be
  ``P X C`` for the tool flip ``C`` its observations use): orientation ``C R C_B`` for its own
  ``C_B``, since ``P X C (C R C_B) = P X R C_B``; its children follow from it.

Names are kept (robosuite reads bodies, sites and joints by name); only start tags inside the
subtree and the reflected meshes' ``scale`` change, the rest of the text stays byte for byte.
Anything else inside the subtree (ball joints, tracking cameras, lights, default classes, Euler
angles) is refused in one line naming the body.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.rotations import matrix_to_quat_xyzw, quat_xyzw_to_matrix
from mirrorgen.scene.xml_edit import TAG, fmt, get_attr, has_attr, set_attr, vector_attr

__all__ = ["MeshReflections", "reflect_subtree", "reflect_meshes", "reflection", "refuse_frame_constraints",
           "has_image_mark", "toggle_image_mark"]

_OTHER_ORIENTATIONS = ("euler", "axisangle", "xyaxes", "zaxis")
_ALLOWED = {"body", "geom", "site", "inertial", "joint", "freejoint", "camera"}
_HINT = "mirror only scenes whose objects are bodies, geoms, sites and hinge/slide joints with quat orientations"


def reflection(m) -> np.ndarray:
    """``I - 2 m m^T`` for a (normalised) normal ``m``."""
    m = np.asarray(m, dtype=np.float64)
    m = m / np.linalg.norm(m)
    return np.eye(3) - 2.0 * np.outer(m, m)


@dataclass
class MeshReflections:
    """Which mesh-frame axis each reflected mesh has negated, and how many reflected geoms use it
    (every geom using a mesh must be reflected alike: the asset is shared)."""

    axes: dict[str, int] = field(default_factory=dict)
    uses: dict[str, int] = field(default_factory=dict)


def _wxyz(tag: str) -> np.ndarray:
    return vector_attr(tag, "quat", [1.0, 0.0, 0.0, 0.0])


def _rot(q_wxyz: np.ndarray) -> np.ndarray:
    return quat_xyzw_to_matrix(np.roll(q_wxyz / np.linalg.norm(q_wxyz), -1))


def _quat_like(rot: np.ndarray, ref_wxyz: np.ndarray) -> np.ndarray:
    """``rot`` as a wxyz quaternion, with the sign nearest ``ref_wxyz``."""
    q = np.roll(matrix_to_quat_xyzw(rot), 1)
    return -q if float(q @ ref_wxyz) < 0 else q


def _nearest_axis(u: np.ndarray) -> int:
    return int(np.argmax(np.abs(u)))


class _Walker:
    """One subtree's start tags rewritten, body by body (the body frames' normals on a stack)."""

    def __init__(self, top: str, m_top: np.ndarray, free_top: bool, meshes: MeshReflections,
                 chosen: dict[str, np.ndarray] | None = None):
        self.top, self.free_top, self.meshes = top, free_top, meshes
        self.chosen = {k: np.asarray(v, dtype=np.float64) for k, v in (chosen or {}).items()}
        self.normals: dict[str, np.ndarray] = {top: np.asarray(m_top, dtype=np.float64)}
        self.joints: list[str] = []

    def refuse(self, what: str) -> MirrorgenError:
        return MirrorgenError(f"body {self.top!r}: {what}; its mirror image cannot be written", key="model_file",
                              hint=_HINT)

    def check(self, name: str, tag: str) -> None:
        if name not in _ALLOWED:
            raise self.refuse(f"<{name}> inside it is not covered by the mirror-image rule")
        for a in _OTHER_ORIENTATIONS + ("class", "childclass"):
            if has_attr(tag, a):
                raise self.refuse(f"<{name} {a}=...> inside it (only quat orientations, no default classes)")

    def element(self, name: str, tag: str, m: np.ndarray, depth: int) -> tuple[str, np.ndarray | None]:
        """The rewritten tag and, for a body, its own normal."""
        self.check(name, tag)
        c = reflection(m)
        out = tag
        if has_attr(tag, "pos"):
            out = set_attr(out, "pos", fmt(c @ vector_attr(tag, "pos", [0, 0, 0])))
        if has_attr(tag, "fromto"):
            ft = vector_attr(tag, "fromto", [0] * 6).reshape(2, 3)
            out = set_attr(out, "fromto", fmt(ft @ c.T))
        if name == "body":
            body = get_attr(tag, "name") or f"<unnamed body in {self.top}>"
            if body in self.chosen:
                child = self.chosen[body]
                out = self._turned(out, tag, c @ _rot(_wxyz(tag)) @ reflection(child))
            else:
                child = _rot(_wxyz(tag)).T @ m
            self.normals[body] = child
            return out, child
        if name == "camera":
            mode = get_attr(tag, "mode") or "fixed"
            if mode != "fixed" or has_attr(tag, "target"):
                raise self.refuse(f"camera {get_attr(tag, 'name') or '?'} in mode {mode!r} (only fixed cameras)")
            return self._turned(out, tag, c @ _rot(_wxyz(tag)) @ reflection(np.eye(3)[0])), None
        if name == "geom":
            return self.geom(out, tag, c, m), None
        if name == "inertial":
            return self.inertial(out, tag, c, m), None
        if name in ("joint", "freejoint"):
            return self.joint(name, out, tag, c, depth), None
        return out, None  # site: orientation kept

    def _oriented(self, out: str, tag: str, c: np.ndarray, k: int) -> str:
        return self._turned(out, tag, c @ _rot(_wxyz(tag)) @ reflection(np.eye(3)[k]))

    @staticmethod
    def _turned(out: str, tag: str, new: np.ndarray) -> str:
        """``out`` with orientation ``new`` (its quat written only where it changes)."""
        q0 = _wxyz(tag)
        if np.allclose(new, _rot(q0), rtol=0, atol=1e-12):
            return out
        return set_attr(out, "quat", fmt(_quat_like(new, q0)))

    def geom(self, out: str, tag: str, c: np.ndarray, m: np.ndarray) -> str:
        mesh = get_attr(tag, "mesh")
        kind = get_attr(tag, "type") or ("mesh" if mesh else "sphere")
        if kind in ("hfield", "sdf"):
            raise self.refuse(f"geom {get_attr(tag, 'name') or '?'} is a {kind}")
        if has_attr(tag, "fromto"):
            if mesh:
                raise self.refuse(f"mesh geom {get_attr(tag, 'name') or '?'} placed by fromto")
            return out
        k = _nearest_axis(_rot(_wxyz(tag)).T @ m)
        if mesh:
            k = self.meshes.axes.setdefault(mesh, k)
            self.meshes.uses[mesh] = self.meshes.uses.get(mesh, 0) + 1
        return self._oriented(out, tag, c, k)

    def inertial(self, out: str, tag: str, c: np.ndarray, m: np.ndarray) -> str:
        if has_attr(tag, "fullinertia"):
            i6 = vector_attr(tag, "fullinertia", [0] * 6)  # ixx iyy izz ixy ixz iyz
            full = np.array([[i6[0], i6[3], i6[4]], [i6[3], i6[1], i6[5]], [i6[4], i6[5], i6[2]]])
            f = c @ full @ c
            return set_attr(out, "fullinertia", fmt([f[0, 0], f[1, 1], f[2, 2], f[0, 1], f[0, 2], f[1, 2]]))
        return self._oriented(out, tag, c, _nearest_axis(_rot(_wxyz(tag)).T @ m))

    def joint(self, name: str, out: str, tag: str, c: np.ndarray, depth: int) -> str:
        kind = "free" if name == "freejoint" else (get_attr(tag, "type") or "hinge")
        jname = get_attr(tag, "name") or "?"
        if kind == "free":
            if depth == 1 and self.free_top:
                return tag  # the object's own free joint: the state places it
            raise self.refuse(f"free joint {jname!r} inside it")
        if kind not in ("hinge", "slide"):
            raise self.refuse(f"{kind} joint {jname!r} inside it (only hinge and slide joints are reflected)")
        a = vector_attr(tag, "axis", [0, 0, 1])
        self.joints.append(jname)
        return set_attr(out, "axis", fmt(-(c @ a) if kind == "hinge" else c @ a))


def _body_start(xml: str, body: str):
    hits = [t for t in TAG.finditer(xml) if t.group(2) == "body" and not t.group(1)
            and get_attr(t.group(0), "name") == body]
    if len(hits) != 1:
        raise MirrorgenError(f"found {len(hits)} <body name={body!r}> tags in the XML, expected one",
                             key="model_file")
    return hits[0]


def reflect_subtree(xml: str, body: str, m_top, meshes: MeshReflections, *, free_top: bool,
                    chosen: dict[str, np.ndarray] | None = None) -> tuple[str, dict[str, np.ndarray], tuple[str, ...]]:
    """The XML with the contents of ``body`` replaced by their mirror image under
    ``C = I - 2 m m^T`` (``m_top``, body frame); the body's own tag (its pose) is not touched.

    Returns the new XML, each body of the subtree with its normal ``m_B`` (body frame), and the
    reflected hinge/slide joints. ``free_top``: the body's own free joint is allowed (left as
    is). Mesh geoms are recorded in ``meshes``; :func:`reflect_meshes` scales the assets.
    ``chosen``: bodies of the subtree whose normal is given (their orientation rewritten to
    match) instead of following from their parent's.
    """
    start = _body_start(xml, body)
    if start.group(4):
        return xml, {body: np.asarray(m_top, float)}, ()
    walker = _Walker(body, m_top, free_top, meshes, chosen)
    if has_attr(start.group(0), "childclass"):  # defaults its contents would take, unseen here
        raise walker.refuse("<body childclass=...> (only quat orientations, no default classes)")
    stack: list[np.ndarray | None] = [walker.normals[body]]  # open elements (None: not a body)
    parts, last = [xml[:start.end()]], start.end()
    for tok in TAG.finditer(xml, start.end()):
        if tok.group(2) is None:  # a comment
            continue
        if tok.group(1):
            stack.pop()
            if not stack:
                break
            continue
        m = next(x for x in reversed(stack) if x is not None)
        depth = sum(x is not None for x in stack)
        new, child = walker.element(tok.group(2), tok.group(0), m, depth)
        parts += [xml[last:tok.start()], new]
        last = tok.end()
        if not tok.group(4):
            stack.append(child)
    parts.append(xml[last:])
    return "".join(parts), walker.normals, tuple(walker.joints)


def reflect_meshes(xml: str, meshes: MeshReflections) -> str:
    """Each reflected mesh's ``<mesh>`` asset with the recorded axis of its ``scale`` negated.

    Refuses a mesh that a geom outside the reflected subtrees uses too (the asset is shared),
    and meshes placed by ``refpos``/``refquat`` (MuJoCo 2's mesh frame)."""
    if not meshes.axes:
        return xml
    users: dict[str, int] = {}
    tags = {}
    for tok in TAG.finditer(xml):
        if tok.group(2) is None or tok.group(1):
            continue
        if tok.group(2) == "geom" and (mesh := get_attr(tok.group(0), "mesh")) in meshes.axes:
            users[mesh] = users.get(mesh, 0) + 1
        elif tok.group(2) == "mesh" and get_attr(tok.group(0), "name") in meshes.axes:
            tags[get_attr(tok.group(0), "name")] = tok
    out = xml
    for mesh, tok in sorted(tags.items(), key=lambda kv: -kv[1].start()):  # from the end: offsets hold
        if users.get(mesh, 0) != meshes.uses[mesh]:
            raise MirrorgenError(f"mesh {mesh!r} is used by {users.get(mesh, 0) - meshes.uses[mesh]} geom(s) outside "
                                 "the objects replaced by their mirror image", key="model_file",
                                 hint="give the mirrored object a mesh asset of its own")
        tag = tok.group(0)
        if has_attr(tag, "refpos") or has_attr(tag, "refquat"):
            raise MirrorgenError(f"mesh {mesh!r} has refpos/refquat: its frame cannot be reflected here",
                                 key="model_file", hint="re-save the model with MuJoCo 3 (mj_saveLastXML)")
        scale = vector_attr(tag, "scale", [1, 1, 1])
        scale[meshes.axes[mesh]] *= -1.0
        out = out[:tok.start()] + set_attr(tag, "scale", fmt(scale)) + out[tok.end():]
    missing = sorted(set(meshes.axes) - set(tags))
    if missing:
        raise MirrorgenError(f"no <mesh name={missing[0]!r}> asset in the XML", key="model_file")
    return out


def refuse_frame_constraints(xml: str, bodies: set[str], sites: set[str]) -> None:
    """Refuse ``connect``/``weld`` equality constraints on the bodies or sites of a mirror image:
    their anchors and relative poses are given in a body frame the mirror image reflects, and
    are not rewritten here. Joint and tendon couplings need nothing (joint values are kept)."""
    in_equality = False
    for tok in TAG.finditer(xml):
        name = tok.group(2)
        if name == "equality":
            in_equality = not tok.group(1) and not tok.group(4)
            continue
        if not in_equality or tok.group(1) or name not in ("connect", "weld"):
            continue
        tag = tok.group(0)
        hit = ({get_attr(tag, "body1"), get_attr(tag, "body2")} & bodies
               or {get_attr(tag, "site1"), get_attr(tag, "site2")} & sites)
        if hit:
            raise MirrorgenError(f"<{name}> equality constraint on {sorted(hit)[0]!r}, part of an object replaced "
                                 "by its mirror image: its anchor is not reflected", key="model_file",
                                 hint="remove the constraint, or mirror only scenes without one on such objects")


def _image_mark(robot_prefix: str) -> str:
    return (f'<custom><text name="mirrorgen_{robot_prefix}mirror_image" data="this robot is the mirror image '
            'of its model (mirrorgen mirror --arm mirror-image)"/></custom>')


def has_image_mark(xml: str, robot_prefix: str) -> bool:
    """Whether ``xml``'s robot is marked as a mirror image (:func:`toggle_image_mark`)."""
    return f'name="mirrorgen_{robot_prefix}mirror_image"' in xml


def toggle_image_mark(xml: str, robot_prefix: str) -> str:
    """``xml`` marked as holding the mirror image of the robot, or unmarked if it was marked:
    the twin of a twin is the original robot. The mark is a ``<custom><text>`` element, which
    MuJoCo keeps and ignores, so that the twin's ``model_file`` itself says how its robot is
    mirrored back (``SceneModel.from_xml`` reads it)."""
    mark = _image_mark(robot_prefix)
    if has_image_mark(xml, robot_prefix):
        if mark not in xml:
            raise MirrorgenError(f"the mirror-image mark of {robot_prefix!r} was edited; cannot unmark it",
                                 key="model_file", hint="restore the <custom> element mirrorgen wrote")
        return xml.replace(mark, "", 1)
    end = xml.rfind("</mujoco>")
    if end < 0:
        raise MirrorgenError("model XML has no </mujoco>", key="model_file")
    return xml[:end] + mark + xml[end:]
