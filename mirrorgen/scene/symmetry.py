"""Mirror symmetry of a set of geoms, decided geometrically from the primitives.

A body's geoms (type, size, pose in the body frame) are reflected and compared with the
originals as multisets within a tolerance; mesh geoms cannot be checked without the mesh
files, so a body with a mesh geom is treated as chiral (:func:`chiral_reason` says so).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mirrorgen.errors import MirrorgenError

__all__ = ["Geom", "geom_sets_match", "geom_set_symmetry_axes", "chiral_reason", "choose_axis", "points_map",
           "axes_str", "same_geom", "AXES"]

#: The candidate local mirror normals: the body frame's x, y and z axes.
AXES = np.eye(3)
AXES.setflags(write=False)


@dataclass(frozen=True, eq=False)
class Geom:
    """A geom expressed in some reference frame (an object's body frame, or the world).

    ``rot`` (3, 3) maps geom-frame vectors into the reference frame; after a reflection it is
    improper, which the comparison in :func:`geom_sets_match` allows for.
    """

    name: str | None
    type: str            # "box", "sphere", "capsule", "cylinder", "ellipsoid", "plane", "mesh", ...
    size: np.ndarray     # (3,) MuJoCo geom_size
    pos: np.ndarray      # (3,)
    rot: np.ndarray      # (3, 3)
    collision: bool      # contype or conaffinity nonzero
    group: int
    mesh: str | None = None

    def transformed(self, linear: np.ndarray, offset=None) -> "Geom":
        """The geom after the map ``x -> linear x + offset`` (a rotation or reflection)."""
        pos = linear @ self.pos + (0.0 if offset is None else offset)
        return Geom(self.name, self.type, self.size, pos, linear @ self.rot, self.collision,
                    self.group, self.mesh)


_BOX_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)


def _point_sets_close(a: np.ndarray, b: np.ndarray, atol: float) -> bool:
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    return bool(np.all(d.min(axis=1) <= atol) and np.all(d.min(axis=0) <= atol))


def same_geom(a: Geom, b: Geom, atol: float) -> bool:
    """Whether geoms ``a`` and ``b`` occupy the same set (same kind of geom), within ``atol`` m."""
    if a.type != b.type or a.collision != b.collision or a.group != b.group:
        return False
    if np.linalg.norm(a.pos - b.pos) > atol:
        return False
    t = a.type
    if t == "sphere":
        return abs(a.size[0] - b.size[0]) <= atol
    if t in ("capsule", "cylinder"):
        if np.any(np.abs(a.size[:2] - b.size[:2]) > atol):
            return False
        ax, bx = a.rot[:, 2], b.rot[:, 2]
        return float(np.linalg.norm(np.cross(ax, bx))) * max(a.size[1], 1e-9) <= atol
    if t == "box":
        if np.any(np.abs(np.sort(a.size) - np.sort(b.size)) > atol):
            return False
        ca = a.pos + (_BOX_CORNERS * a.size) @ a.rot.T
        cb = b.pos + (_BOX_CORNERS * b.size) @ b.rot.T
        return _point_sets_close(ca, cb, atol)
    if t == "ellipsoid":
        ma = a.rot @ np.diag(a.size ** 2) @ a.rot.T
        mb = b.rot @ np.diag(b.size ** 2) @ b.rot.T
        scale = max(float(np.max(a.size)), 1e-9)
        return float(np.max(np.abs(ma - mb))) <= 2.0 * scale * atol
    if t == "plane":
        return (np.all(np.abs(a.size - b.size) <= atol)
                and float(np.linalg.norm(a.rot[:, 2] - b.rot[:, 2])) <= 1e-6)
    # mesh, hfield, sdf: the shape is unknown here, so no match (the caller reports why).
    return False


def geom_sets_match(a, b, atol: float = 1e-5) -> bool:
    """Whether geom lists ``a`` and ``b`` are equal as multisets (greedy matching within ``atol``)."""
    a, b = list(a), list(b)
    if len(a) != len(b):
        return False
    used = [False] * len(b)
    for ga in a:
        for j, gb in enumerate(b):
            if not used[j] and same_geom(ga, gb, atol):
                used[j] = True
                break
        else:
            return False
    return True


def geom_set_symmetry_axes(geoms, atol: float = 1e-5, candidates=AXES) -> tuple[np.ndarray, ...]:
    """The candidate local normals ``m`` whose reflection ``I - 2 m m^T`` (through the frame
    origin) maps ``geoms`` onto itself. An empty geom set is symmetric for every candidate."""
    geoms = list(geoms)
    out = []
    for m in np.asarray(candidates, dtype=np.float64):
        m = m / np.linalg.norm(m)
        c = np.eye(3) - 2.0 * np.outer(m, m)
        if geom_sets_match([g.transformed(c) for g in geoms], geoms, atol):
            m = m.copy()
            m.setflags(write=False)
            out.append(m)
    return tuple(out)


def chiral_reason(geoms, axes) -> str | None:
    """Why a body with no symmetry ``axes`` is chiral (None when it has one)."""
    if axes:
        return None
    meshes = sorted({g.mesh or "?" for g in geoms if g.type in ("mesh", "hfield", "sdf")})
    if meshes:
        return ("has mesh/height-field geoms (" + ", ".join(meshes[:4]) + ") whose mirror symmetry "
                "cannot be checked from the XML")
    return "no reflection across its local x, y or z plane maps its geoms onto themselves"


def choose_axis(axes, local_normal) -> np.ndarray:
    """The axis among ``axes`` most aligned with ``local_normal`` (the mirror normal in the body
    frame); ties go to the earlier axis. With coordinate axes as candidates the choice is the
    same for a pose and its mirror image, which keeps mirroring an involution."""
    u = np.asarray(local_normal, dtype=np.float64)
    best, best_val = None, -1.0
    for m in axes:
        val = abs(float(m @ u))
        if val > best_val + 1e-9:
            best, best_val = m, val
    if best is None:
        raise MirrorgenError("no symmetry axis to choose from")
    return best


def points_map(a: np.ndarray, b: np.ndarray, atol: float) -> bool:
    """Whether point sets ``a`` and ``b`` are the same set within ``atol`` (empty sets match)."""
    if len(a) == 0:
        return True
    return _point_sets_close(np.asarray(a), np.asarray(b), atol)


def axes_str(axes) -> str:
    """Axes as ``x/y/z`` (other unit vectors as rounded lists), for summaries."""
    names = []
    for m in axes:
        i = int(np.argmax(np.abs(m)))
        names.append("xyz"[i] if abs(abs(m[i]) - 1) < 1e-9 else str(np.round(m, 3).tolist()))
    return "/".join(names)
