"""Rotation conventions used everywhere in mirrorgen.

* Quaternions are ``xyzw`` (scalar last), as robosuite observations store them and as
  scipy's :class:`~scipy.spatial.transform.Rotation` uses by default. Every function that
  takes or returns a quaternion says ``xyzw`` in its name.
* Rotation matrices are active and batch-first ``(..., 3, 3)``; ``R`` maps vectors from the
  rotated (e.g. tool) frame into the fixed (e.g. world) frame: ``v_world = R @ v_tool``.
* Rotation vectors (axis-angle) are ``(..., 3)``: unit axis times angle in radians.

All functions accept a single item (``(4,)``, ``(3, 3)``, ``(3,)``) or any leading batch
shape and return the same leading shape. Conversions go through the quaternion, which is exact
near the angle pi where naive ``acos``/``log`` formulas lose the axis.

The conversions are computed here, in numpy, with the formulas scipy's
:class:`~scipy.spatial.transform.Rotation` uses (Shepperd's method, Taylor series at small
angles), and tested against scipy as the reference (tests/test_geometry_rotations_scipy.py):
importing scipy (0.2-0.6 s) cost more than ``inspect`` or mirroring a small file takes.
"""
from __future__ import annotations

import math

import numpy as np

from mirrorgen.errors import MirrorgenError

__all__ = [
    "quat_xyzw_to_matrix",
    "matrix_to_quat_xyzw",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "quat_xyzw_multiply",
    "quat_xyzw_signs_like",
    "quat_xyzw_w_nonnegative",
    "matrix_to_quat_xyzw_mat2quat",
    "quat_xyzw_to_matrix_quat2mat",
    "relative_quat_xyzw_mat2pose",
    "mean_rotation",
    "is_rotation",
    "project_to_so3",
    "rotation_angle_deg",
]


# --------------------------------------------------------------------------------------
# Input checks shared by the geometry modules: each returns a float64 copy or raises a
# one-line MirrorgenError naming the argument.
# --------------------------------------------------------------------------------------

def as_array(x, tail: tuple[int, ...], name: str, *, min_batch_ndim: int = 0, copy: bool = True) -> np.ndarray:
    """Float64 copy of ``x`` whose trailing dimensions must equal ``tail``; finite values only.
    ``copy=False``: ``x`` itself when it already is a float64 array (for callers that only
    read it)."""
    try:
        a = np.array(x, dtype=np.float64) if copy else np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MirrorgenError(f"{name} must be a numeric array ({exc})", key=name) from None
    nt = len(tail)
    if a.ndim < nt + min_batch_ndim or tuple(a.shape[a.ndim - nt:]) != tuple(tail):
        lead = ["N"] * min_batch_ndim if min_batch_ndim else ["..."]
        want = "(" + ", ".join(lead + [str(t) for t in tail]) + ")"
        raise MirrorgenError(f"{name} must have shape {want}, got {tuple(a.shape)}", key=name)
    if not np.isfinite(a).all():
        raise MirrorgenError(f"{name} contains non-finite values (nan or inf)", key=name)
    return a


def as_unit_vector(x, name: str, *, eps: float = 1e-12) -> np.ndarray:
    """A single (3,) vector scaled to unit length; zero vectors are rejected."""
    v = as_array(x, (3,), name)
    if v.ndim != 1:
        raise MirrorgenError(f"{name} must be a single 3-vector, got shape {v.shape}", key=name)
    norm = float(np.linalg.norm(v))
    if norm < eps:
        raise MirrorgenError(f"{name} must be nonzero, got {v.tolist()}", key=name)
    return v / norm


def as_rotation_matrices(x, name: str) -> np.ndarray:
    """``(..., 3, 3)`` float64 matrices (not checked to be rotations: see :func:`is_rotation`)."""
    return as_array(x, (3, 3), name)


# --------------------------------------------------------------------------------------
# Conversions
# --------------------------------------------------------------------------------------

def quat_xyzw_to_matrix(quat_xyzw) -> np.ndarray:
    """``(..., 4)`` xyzw quaternions -> ``(..., 3, 3)`` rotation matrices.

    Inputs are normalised (robosuite stores float32 quaternions, slightly off unit length);
    a zero quaternion is an error rather than a silent identity. The closed form (the one
    scipy's ``Rotation.as_matrix`` evaluates) is exact for every unit quaternion, so this
    direction needs no scipy: ``inspect`` and small files start without its import.

    >>> quat_xyzw_to_matrix([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)]).round(12) + 0.0
    array([[ 0., -1.,  0.],
           [ 1.,  0.,  0.],
           [ 0.,  0.,  1.]])
    """
    q = as_array(quat_xyzw, (4,), "quat_xyzw")
    lead = q.shape[:-1]
    flat = q.reshape(-1, 4)
    norm = np.linalg.norm(flat, axis=-1, keepdims=True)
    if flat.size and np.min(norm) < 1e-12:
        raise MirrorgenError("quat_xyzw contains a zero quaternion", key="quat_xyzw")
    x, y, z, w = (flat / np.where(norm > 0, norm, 1.0)).T
    xx, yy, zz, ww = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    m = np.empty((flat.shape[0], 3, 3))
    m[:, 0, 0], m[:, 0, 1], m[:, 0, 2] = xx - yy - zz + ww, 2 * (xy - zw), 2 * (xz + yw)
    m[:, 1, 0], m[:, 1, 1], m[:, 1, 2] = 2 * (xy + zw), -xx + yy - zz + ww, 2 * (yz - xw)
    m[:, 2, 0], m[:, 2, 1], m[:, 2, 2] = 2 * (xz - yw), 2 * (yz + xw), -xx - yy + zz + ww
    return m.reshape(lead + (3, 3))


def _orthonormal(flat: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` proper rotations, each replaced by its nearest rotation (SVD) when it is
    not orthonormal (float32 storage, accumulated error), with scipy's test: ``M M^T`` within
    1e-12 of I off the diagonal and 1e-12 + 1e-5 on it."""
    eye = np.eye(3)
    gram = flat @ np.swapaxes(flat, -1, -2)
    off = ~np.all(np.abs(gram - eye) <= 1e-12 + 1e-5 * eye, axis=(-1, -2))
    if np.any(off):
        flat = flat.copy()
        u, _, vt = np.linalg.svd(flat[off])
        flat[off] = u @ vt
    return flat


def _quats_of_orthonormal(m: np.ndarray) -> np.ndarray:
    """Shepperd's method: of the four algebraically equal expressions for the quaternion, use
    the one built on the largest of (m00, m11, m22, trace), so nothing is divided by a small
    number at any angle. ``(N, 3, 3)`` -> ``(N, 4)`` unit xyzw."""
    trace = np.einsum("nii->n", m)
    choice = np.argmax(np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2], trace], axis=-1), axis=-1)
    q = np.empty((m.shape[0], 4))
    w = choice == 3
    q[w] = np.stack([m[w, 2, 1] - m[w, 1, 2], m[w, 0, 2] - m[w, 2, 0], m[w, 1, 0] - m[w, 0, 1], 1 + trace[w]], -1)
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        c = choice == i
        q[c, i] = 1 - trace[c] + 2 * m[c, i, i]
        q[c, j] = m[c, j, i] + m[c, i, j]
        q[c, k] = m[c, k, i] + m[c, i, k]
        q[c, 3] = m[c, k, j] - m[c, j, k]
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def matrix_to_quat_xyzw(rot, *, canonical: bool = False) -> np.ndarray:
    """``(..., 3, 3)`` rotation matrices -> ``(..., 4)`` unit xyzw quaternions.

    The sign of a quaternion is arbitrary; with ``canonical=True`` it is fixed to ``w >= 0``.
    For time series prefer mirroring quaternions directly
    (:func:`mirrorgen.poses.mirror_pos_quat_xyzw`), which keeps sign continuity.
    Shepperd's method on the nearest rotation: the values and signs of scipy's
    ``Rotation.from_matrix(m).as_quat()`` (tests/test_geometry_rotations_scipy.py checks).

    >>> matrix_to_quat_xyzw(np.diag([-1.0, -1.0, 1.0])).round(12) + 0.0
    array([0., 0., 1., 0.])
    """
    r = as_rotation_matrices(rot, "rot")
    lead = r.shape[:-2]
    flat = r.reshape(-1, 3, 3)
    if flat.shape[0] == 0:
        return np.zeros(lead + (4,))
    if np.any(np.linalg.det(flat) <= 0):
        raise MirrorgenError("rot contains a matrix with non-positive determinant (not a rotation)", key="rot")
    q = _quats_of_orthonormal(_orthonormal(flat))
    if canonical:
        q = np.where(_negative_hemisphere(q)[:, None], -q, q)
    return q.reshape(lead + (4,))


def _negative_hemisphere(q: np.ndarray) -> np.ndarray:
    """Rows whose canonical form is ``-q``: ``w < 0``, or ``w == 0`` and the first nonzero of
    x, y, z negative (the tie-break that makes ``canonical`` unique)."""
    neg = q[:, 3] < 0
    tie = q[:, 3] == 0
    for i in range(3):
        neg |= tie & (q[:, i] < 0)
        tie &= q[:, i] == 0
    return neg


def rotvec_to_matrix(rotvec) -> np.ndarray:
    """``(..., 3)`` axis-angle vectors (radians) -> ``(..., 3, 3)`` rotation matrices.

    Through the quaternion ``(sin(a/2) v/a, cos(a/2))``, with the Taylor series of
    ``sin(a/2)/a`` below 1e-3 rad, where the ratio loses digits.

    >>> rotvec_to_matrix([0.0, 0.0, np.pi / 2]).round(12) + 0.0
    array([[ 0., -1.,  0.],
           [ 1.,  0.,  0.],
           [ 0.,  0.,  1.]])
    """
    v = as_array(rotvec, (3,), "rotvec")
    lead = v.shape[:-1]
    flat = v.reshape(-1, 3)
    if flat.shape[0] == 0:
        return np.zeros(lead + (3, 3))
    angle = np.linalg.norm(flat, axis=-1, keepdims=True)
    a2 = angle * angle
    small = angle <= 1e-3
    scale = np.where(small, 0.5 - a2 / 48 + a2 * a2 / 3840, np.sin(angle / 2) / np.where(small, 1.0, angle))
    return quat_xyzw_to_matrix(np.concatenate([flat * scale, np.cos(angle / 2)], axis=-1)).reshape(lead + (3, 3))


def matrix_to_rotvec(rot) -> np.ndarray:
    """``(..., 3, 3)`` rotation matrices -> ``(..., 3)`` axis-angle vectors, angle in [0, pi].

    Goes through the quaternion, so the axis stays accurate at angles near pi (where the
    matrix logarithm's ``sin(theta)`` denominator vanishes): ``a = 2 atan2(|v|, w)`` with
    ``w >= 0``, and the Taylor series of ``a / sin(a/2)`` below 1e-3 rad. At exactly pi, ``w``
    and ``-w`` are the same rotation and either may be returned.

    >>> matrix_to_rotvec(rotvec_to_matrix([0.3, -0.2, 0.1])).round(12) + 0.0
    array([ 0.3, -0.2,  0.1])
    """
    r = as_rotation_matrices(rot, "rot")
    lead = r.shape[:-2]
    flat = r.reshape(-1, 3, 3)
    if flat.shape[0] == 0:
        return np.zeros(lead + (3,))
    q = matrix_to_quat_xyzw(flat, canonical=True)
    angle = 2 * np.arctan2(np.linalg.norm(q[:, :3], axis=-1, keepdims=True), q[:, 3:])
    a2 = angle * angle
    small = angle <= 1e-3
    scale = np.where(small, 2 + a2 / 12 + 7 * a2 * a2 / 2880, angle / np.where(small, 1.0, np.sin(angle / 2)))
    return (scale * q[:, :3]).reshape(lead + (3,))


def quat_xyzw_multiply(a_xyzw, b_xyzw) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of xyzw quaternions, broadcasting over leading dims.

    Implemented directly (not via scipy) so that neither normalisation nor sign
    canonicalisation touches the result: mirroring relies on the exact algebraic product.
    The rotation of ``a ⊗ b`` is ``R(a) @ R(b)``.
    """
    a = as_array(a_xyzw, (4,), "a_xyzw", copy=False)
    b = as_array(b_xyzw, (4,), "b_xyzw", copy=False)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 1] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 2] = aw * bz + ax * by - ay * bx + az * bw
    out[..., 3] = aw * bw - ax * bx - ay * by - az * bz
    return out


# --------------------------------------------------------------------------------------
# Signs: ``q`` and ``-q`` are one rotation but two different inputs to a network
# --------------------------------------------------------------------------------------

def quat_xyzw_signs_like(quat_xyzw, reference_xyzw) -> np.ndarray:
    """``(T, 4)`` quaternions, each row negated where it points away from ``reference``'s row.

    ``reference`` holds the sign a sensor would report (e.g. MuJoCo's ``xquat`` of the same
    state). A reference row of NaN means "unknown": that row keeps the sign continuous with the
    row before it (quaternions from a simulation are continuous in time), the first row its own.

    >>> quat_xyzw_signs_like([[0.0, 0.0, 0.0, -1.0]], [[0.0, 0.0, 0.1, 0.99]]).tolist()
    [[-0.0, -0.0, -0.0, 1.0]]
    """
    q = np.array(quat_xyzw, dtype=np.float64)
    ref = np.asarray(reference_xyzw, dtype=np.float64)
    if q.ndim != 2 or q.shape[-1] != 4 or ref.shape != q.shape:
        raise MirrorgenError(f"quaternions {q.shape} and reference {ref.shape} must both be (T, 4)",
                             key="quat_xyzw")
    known = np.all(np.isfinite(ref), axis=-1)
    flip = known & (np.sum(q * np.where(np.isfinite(ref), ref, 0.0), axis=-1) < 0.0)
    q[flip] *= -1.0
    for t in np.flatnonzero(~known):
        if t > 0 and float(q[t] @ q[t - 1]) < 0.0:
            q[t] *= -1.0
    return q


def quat_xyzw_w_nonnegative(quat_xyzw) -> np.ndarray:
    """Quaternions with ``w >= 0`` (rows with ``w < 0`` negated; ``w == 0`` kept): the sign
    robosuite's ``transform_utils.mat2quat`` returns, used by its relative-pose observables.

    >>> quat_xyzw_w_nonnegative([[0.1, 0.2, 0.3, -0.9]]).tolist()
    [[-0.1, -0.2, -0.3, 0.9]]
    """
    q = np.array(quat_xyzw, dtype=np.float64)
    neg = q[..., 3] < 0.0
    q[neg] *= -1.0
    return q


def matrix_to_quat_xyzw_mat2quat(matrices) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` as robosuite's ``transform_utils.mat2quat`` gives them
    (xyzw): the eigenvector of Bar-Itzhack's symmetric 4x4 matrix ``K``, built in float32 from
    the matrix, for its largest eigenvalue, negated when ``w < 0``. robosuite compiles
    ``mat2quat`` with numba (its default ``macros.ENABLE_NUMBA``), whose ``eigh`` is LAPACK's
    float32 ``ssyevd`` as SciPy ships it, so this calls ``scipy.linalg.eigh(driver="evd")``:
    the same bits (NumPy's own ``eigh`` differs in the last float32 digit). For half turns
    ``w`` is 0 up to that rounding and the sign of the whole quaternion is the solver's: only
    the same float32 matrix gives the same quaternion, which is why a twin's half turns are
    read from the twin's own state (:func:`mirrorgen.mirror.rules.mirror_with_layout`).

    >>> matrix_to_quat_xyzw_mat2quat(np.diag([-1.0, -1.0, 1.0])).round(6).tolist()
    [0.0, 0.0, 1.0, 0.0]
    """
    r = np.asarray(matrices, dtype=np.float64).astype(np.float32)
    single = r.ndim == 2
    r = r.reshape(-1, 3, 3)
    m = {(i, j): r[:, i, j] for i in range(3) for j in range(3)}
    z = np.zeros_like(m[0, 0])
    k = np.stack([np.stack([m[0, 0] - m[1, 1] - m[2, 2], z, z, z], -1),
                  np.stack([m[0, 1] + m[1, 0], m[1, 1] - m[0, 0] - m[2, 2], z, z], -1),
                  np.stack([m[0, 2] + m[2, 0], m[1, 2] + m[2, 1], m[2, 2] - m[0, 0] - m[1, 1], z], -1),
                  np.stack([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1], m[0, 0] + m[1, 1] + m[2, 2]], -1)],
                 axis=-2) / np.float32(3.0)
    from scipy.linalg import eigh  # only here: mirror runs without SciPy otherwise (start-up)

    best = np.empty((len(k), 4), dtype=np.float32)
    for n, kn in enumerate(k):  # the lower triangle, as numba's eigh reads it
        w, v = eigh(kn, lower=True, driver="evd", check_finite=False)
        best[n] = v[:, int(np.argmax(w))]  # x y z w
    best = np.where(best[:, 3:4] < 0.0, -best, best).astype(np.float64)
    return best[0] if single else best.reshape(np.shape(matrices)[:-2] + (4,))


def quat_xyzw_to_matrix_quat2mat(quat_xyzw) -> np.ndarray:
    """One xyzw quaternion ``(4,)`` as robosuite's ``transform_utils.quat2mat`` gives its matrix
    (float64 ``(3, 3)``), bit for bit: the quaternion cast to float32 and normalised there, as
    numba compiles it (``np.dot`` in float32, the scale ``sqrt(2 / n)`` in float64, the products
    in float32, the sums in float64). Its rounding decides :func:`relative_quat_xyzw_mat2pose`'s
    sign at half turns.

    >>> quat_xyzw_to_matrix_quat2mat(np.array([0.0, 0.0, 1.0, 0.0])).round(6).tolist()
    [[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]
    """
    q = np.asarray(quat_xyzw, dtype=np.float64).astype(np.float32)[[3, 0, 1, 2]]
    n = np.dot(q, q)
    if n < _QUAT2MAT_EPS:
        return np.identity(3)
    q = (q.astype(np.float64) * math.sqrt(2.0 / np.float64(n))).astype(np.float32)
    q2 = np.outer(q, q)

    def g(i: int, j: int) -> np.float64:
        return np.float64(q2[i, j])
    return np.array([[1.0 - g(2, 2) - g(3, 3), np.float64(q2[1, 2] - q2[3, 0]), np.float64(q2[1, 3] + q2[2, 0])],
                     [np.float64(q2[1, 2] + q2[3, 0]), 1.0 - g(1, 1) - g(3, 3), np.float64(q2[2, 3] - q2[1, 0])],
                     [np.float64(q2[1, 3] - q2[2, 0]), np.float64(q2[2, 3] + q2[1, 0]), 1.0 - g(1, 1) - g(2, 2)]])


#: robosuite's ``transform_utils.EPS``
_QUAT2MAT_EPS = np.finfo(float).eps * 4.0


def relative_quat_xyzw_mat2pose(ref_xyzw, quat_xyzw) -> np.ndarray:
    """Rows ``(T, 4)`` of the orientation of frame ``quat_xyzw`` in frame ``ref_xyzw`` (both world
    xyzw, ``(T, 4)``) as robosuite's object sensors compute it (PickPlace's ``Can_to_robot0_eef_quat``:
    ``mat2pose(pose_in_A_to_pose_in_B(pose2mat(obj), pose_inv(pose2mat(eef))))``), bit for bit:
    each rotation from :func:`quat_xyzw_to_matrix_quat2mat` stored in robosuite's float32 pose
    matrix, the reference's transposed into a float64 one, their 4x4 product, and
    :func:`matrix_to_quat_xyzw_mat2quat`. Positions do not enter the rotation block."""
    ref, obj = (np.asarray(q, dtype=np.float64).reshape(-1, 4) for q in (ref_xyzw, quat_xyzw))
    rel = np.empty((len(ref), 3, 3))
    for t, (a, b) in enumerate(zip(ref, obj)):
        pose_a, pose_b = np.zeros((4, 4), dtype=np.float32), np.zeros((4, 4), dtype=np.float32)
        pose_a[:3, :3], pose_b[:3, :3] = quat_xyzw_to_matrix_quat2mat(a), quat_xyzw_to_matrix_quat2mat(b)
        pose_a[3, 3] = pose_b[3, 3] = 1.0
        inv = np.zeros((4, 4))
        inv[:3, :3] = pose_a[:3, :3].T
        inv[3, 3] = 1.0
        rel[t] = inv.dot(pose_b)[:3, :3]
    return matrix_to_quat_xyzw_mat2quat(rel)


# --------------------------------------------------------------------------------------
# Averaging, checks, projection, distances
# --------------------------------------------------------------------------------------

def mean_rotation(rot) -> np.ndarray:
    """Chordal L2 mean of ``(N, 3, 3)`` rotations -> ``(3, 3)``: the rotation nearest (Frobenius
    norm) to their element-wise mean, which is what scipy's ``Rotation.mean`` computes through
    quaternions (Markley et al. 2007); the SVD form needs no scipy import.

    Unlike averaging matrices element-wise, the result is a proper rotation, and it is
    equivariant: ``mean(A R_i B) = A mean(R_i) B`` for rotations — and for the mirror map
    ``R -> S R C`` — which is what makes the mirrored dataset share its reference frame.
    A single ``(3, 3)`` rotation is returned as-is (projected onto SO(3)).

    >>> half = rotvec_to_matrix([[0.0, 0.0, 0.2], [0.0, 0.0, -0.2]])
    >>> mean_rotation(half).round(12) + 0.0
    array([[1., 0., 0.],
           [0., 1., 0.],
           [0., 0., 1.]])
    """
    r = as_rotation_matrices(rot, "rot")
    flat = r.reshape(-1, 3, 3)
    if flat.shape[0] == 0:
        raise MirrorgenError("mean_rotation needs at least one rotation", key="rot")
    return project_to_so3(flat.mean(axis=0))


def is_rotation(rot, atol: float = 1e-9):
    """Whether each ``(..., 3, 3)`` matrix is orthonormal with determinant +1 (within atol).

    Returns a boolean array of the leading shape (a numpy bool for a single matrix).
    """
    r = as_rotation_matrices(rot, "rot")
    eye = np.eye(3)
    gram = np.swapaxes(r, -1, -2) @ r
    ortho = np.all(np.abs(gram - eye) <= atol, axis=(-1, -2))
    proper = np.abs(np.linalg.det(r) - 1.0) <= atol
    return ortho & proper


def project_to_so3(rot) -> np.ndarray:
    """Nearest rotation (Frobenius norm) to each ``(..., 3, 3)`` matrix, via SVD.

    Useful to clean accumulated float error or float32 storage before exact identities are
    checked; the determinant fix keeps the result proper even for reflections.
    """
    r = as_rotation_matrices(rot, "rot")
    u, _, vt = np.linalg.svd(r)
    d = np.sign(np.linalg.det(u @ vt))
    d = np.where(d == 0, 1.0, d)
    u = u.copy()
    u[..., :, 2] *= d[..., None]
    return u @ vt


def rotation_angle_deg(rot_a, rot_b) -> np.ndarray:
    """Geodesic angle between rotations, in degrees in [0, 180]; broadcasts over batches.

    Uses ``atan2(|sin|, cos)`` of the relative rotation ``Ra^T Rb``, accurate at 0 and at 180
    degrees where ``acos((tr - 1) / 2)`` is not.
    """
    a = as_rotation_matrices(rot_a, "rot_a")
    b = as_rotation_matrices(rot_b, "rot_b")
    rel = np.swapaxes(a, -1, -2) @ b
    cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    skew = rel - np.swapaxes(rel, -1, -2)
    sin = np.linalg.norm(skew, axis=(-2, -1)) / (2.0 * np.sqrt(2.0))
    return np.degrees(np.arctan2(sin, cos))
