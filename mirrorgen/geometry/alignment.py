"""Tool-frame flip ``C`` and alignment rotation ``Q`` for mirroring end-effector poses.

Reflecting a world-from-tool rotation ``R`` gives ``S R``, which has det -1; a reflection
on the tool side makes it proper again: ``R* = S R C``. ``C`` is not arbitrary: to make
the demonstrations' initial tool pose (their mean ``R_ref``) map to itself, ``C`` must be
the reflection conjugate to ``S``, ``C = R_ref^T S R_ref = I - 2 m m^T`` with the *tool-frame*
mirror normal ``m = R_ref^T n``. Then ``S R_ref C = R_ref``.

``Q`` is a tool-frame rotation with ``Q e1 = m``, so ``C = Q E Q^T`` with ``E = diag(-1, 1, 1)``:
in the aligned tool frame ``R Q`` the flip is always the fixed ``E``, which makes the
re-centred representations (:mod:`mirrorgen.geometry.recentre`) mirror by a constant sign pattern.
``Q`` is built as ``G_tool @ Pi``: ``Pi`` a canonical signed permutation sending ``e1`` to the
tool axis ``a`` closest to the normal, and ``G_tool`` the smallest rotation taking ``a`` onto
``m`` exactly, so ``Q`` stays close to a permutation (near identity when the tool x axis
already points along the normal).

For robosuite's Panda at home with the mirror plane y = 0: the grip-site frame has its x
axis along world y, so ``Q ≈ I`` and ``C ≈ diag(-1, 1, 1)``; the hand body frame (what
``robot0_eef_quat`` reports) has its y axis along -world y, so ``C ≈ diag(1, -1, 1)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.rotations import as_rotation_matrices, as_unit_vector, is_rotation, mean_rotation

__all__ = ["E", "Alignment", "tool_flip_from_axis", "canonical_axis_rotation", "compute_alignment"]

E = np.diag([-1.0, 1.0, 1.0])
E.setflags(write=False)
"""The flip in the aligned tool frame: reflection across the aligned frame's y-z plane."""

# Pi for each tool axis (index, sign): the smallest rotation taking e1 to that axis
# (a quarter turn about e1 x a), and a half turn about z for -e_x. Columns are images of e1..e3.
_CANONICAL_PI = {
    (0, 1): np.eye(3),
    (0, -1): np.diag([-1.0, -1.0, 1.0]),
    (1, 1): np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    (1, -1): np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    (2, 1): np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
    (2, -1): np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),
}
for _m in _CANONICAL_PI.values():
    _m.setflags(write=False)


@dataclass(frozen=True, eq=False)
class Alignment:
    """Result of :func:`compute_alignment` (all matrices in the tool frame).

    ``Q`` (3, 3) rotation with ``Q e1 = tool_normal``; ``C = Q E Q^T`` (3, 3) the tool flip;
    ``axis_index`` 0/1/2 and ``axis_sign`` ±1 name the tool axis ``a`` closest to the mirror
    normal; ``tool_normal`` is ``m = R_ref^T n``; ``reference_rotation`` is ``R_ref``
    (world-from-tool), the fixed point of ``R -> S R C``.
    """

    Q: np.ndarray
    C: np.ndarray
    axis_index: int
    axis_sign: int
    tool_normal: np.ndarray
    reference_rotation: np.ndarray

    @property
    def axis(self) -> np.ndarray:
        """The chosen tool axis ``a`` as a signed unit vector."""
        a = np.zeros(3)
        a[self.axis_index] = float(self.axis_sign)
        return a


def tool_flip_from_axis(m) -> np.ndarray:
    """``C = I - 2 m m^T`` for a tool-frame axis ``m`` (normalised): the tool-side reflection.

    >>> tool_flip_from_axis([0, 1, 0]).tolist()
    [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]
    """
    u = as_unit_vector(m, "m")
    return np.eye(3) - 2.0 * np.outer(u, u)


def canonical_axis_rotation(axis_index: int, axis_sign: int) -> np.ndarray:
    """The fixed proper signed permutation ``Pi`` with ``Pi e1 = sign * e_index``."""
    key = (int(axis_index), int(axis_sign))
    if key not in _CANONICAL_PI:
        raise MirrorgenError(f"no tool axis index {axis_index} sign {axis_sign}: "
                             "index must be 0, 1 or 2 and sign +1 or -1", key="axis")
    return _CANONICAL_PI[key].copy()


def _smallest_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Minimal-angle rotation taking unit vector ``a`` to unit vector ``b``.

    Rodrigues in the form ``I + [v]x + [v]x^2 / (1 + c)`` (``v = a x b``, ``c = a . b``) is
    exact for ``a ≈ b``; for ``a ≈ -b`` it is ill-posed and we take a half turn about an axis
    perpendicular to ``a`` (any such axis is a minimal rotation).
    """
    c = float(a @ b)
    if c < -1.0 + 1e-10:
        # Perpendicular axis: cross with the basis vector least aligned with a.
        helper = np.eye(3)[int(np.argmin(np.abs(a)))]
        k = np.cross(a, helper)
        k /= np.linalg.norm(k)
        return 2.0 * np.outer(k, k) - np.eye(3)
    v = np.cross(a, b)
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + vx + (vx @ vx) / (1.0 + c)


def compute_alignment(initial_rotations, normal) -> Alignment:
    """Alignment for world-from-tool ``initial_rotations`` (N, 3, 3) and world ``normal`` (3,).

    The tool axis ``a`` is the one of ±e_x, ±e_y, ±e_z whose mean world direction
    ``mean_i(R_i a)`` makes the smallest angle with ``n`` (ties resolve to the lower index).
    A single rotation ``(3, 3)`` is accepted (then ``R_ref`` is that rotation).
    """
    rots = as_rotation_matrices(initial_rotations, "initial_rotations").reshape(-1, 3, 3)
    if rots.shape[0] == 0:
        raise MirrorgenError("initial_rotations is empty", key="initial_rotations")
    if not np.all(is_rotation(rots, atol=1e-5)):
        raise MirrorgenError("initial_rotations are not all proper rotations (orthonormal, det +1)",
                             key="initial_rotations")
    n = as_unit_vector(normal, "normal")

    r_ref = mean_rotation(rots)
    m = r_ref.T @ n
    m /= np.linalg.norm(m)

    # Columns of mean_i R_i are the mean world directions of the tool axes e_x, e_y, e_z.
    mean_dirs = rots.mean(axis=0)
    norms = np.linalg.norm(mean_dirs, axis=0)
    cosines = np.where(norms > 1e-12, (n @ mean_dirs) / np.maximum(norms, 1e-12), 0.0)
    axis_index = int(np.argmax(np.abs(cosines)))
    axis_sign = 1 if cosines[axis_index] >= 0.0 else -1

    pi = _CANONICAL_PI[(axis_index, axis_sign)]
    a = pi[:, 0]
    g_tool = _smallest_rotation(a, m)
    q = g_tool @ pi
    c = tool_flip_from_axis(m)

    for arr in (q, c, m, r_ref):
        arr.setflags(write=False)
    return Alignment(Q=q, C=c, axis_index=axis_index, axis_sign=axis_sign,
                     tool_normal=m, reference_rotation=r_ref)
