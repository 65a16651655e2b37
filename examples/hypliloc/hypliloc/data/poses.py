"""Pose maths in numpy (float64, vectorised over leading axes).

Conventions used across hypliloc:

- A pose is a homogeneous matrix ``T: (..., 4, 4)`` mapping sensor coordinates to world coordinates.
- Euler angles follow the Oxford SDK / NCLT convention ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
- Quaternions are ``(w, x, y, z)`` with ``w >= 0`` (the hemisphere is fixed so ``q`` and ``-q``, which are the
  same rotation, map to one representative).
- The rotation target of the network is the log-quaternion ``log q = v / |v| * acos(w)`` (a 3-vector, half the
  rotation angle in length), as in MapNet / PointLoc / HypLiLoc; ``qexp`` is its inverse.
- The log-quaternion is cut where the rotation angle reaches a half turn (``w = 0``): rotations either side of it
  have targets of length ``pi/2`` pointing in opposite directions. The network therefore regresses the rotation
  relative to a reference ``q_ref`` of the training split (:func:`heading_gap_reference`, :func:`rotation_target`,
  :func:`rotation_from_target`), chosen so that the cut falls on the heading the training drives use least.
- Metrics: translation error ``|t1 - t2|`` in metres, rotation error ``2 acos(|<q1, q2>|)`` in degrees.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "se3_from_xyzrpy",
    "xyzrpy_from_se3",
    "rotation_from_rpy",
    "rpy_from_rotation",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "canonical_quaternion",
    "qlog",
    "qexp",
    "quaternion_multiply",
    "quaternion_conjugate",
    "heading_gap_reference",
    "rotation_target",
    "rotation_from_target",
    "slerp",
    "interpolate_poses",
    "rotation_error_deg",
    "translation_error",
]

#: Below this norm of the quaternion's vector part (or of a log-quaternion), the series forms are used.
_SMALL = 1e-12


def _f64(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def rotation_from_rpy(roll, pitch, yaw) -> np.ndarray:
    """Rotation matrices ``R = Rz(yaw) Ry(pitch) Rx(roll)``; angles in radians, broadcast -> ``(..., 3, 3)``."""
    roll, pitch, yaw = np.broadcast_arrays(_f64(roll), _f64(pitch), _f64(yaw))
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    R = np.empty(roll.shape + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def se3_from_xyzrpy(x, y, z, roll, pitch, yaw) -> np.ndarray:
    """Homogeneous poses ``(..., 4, 4)`` with translation ``(x, y, z)`` and ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    x, y, z, roll, pitch, yaw = np.broadcast_arrays(*(_f64(a) for a in (x, y, z, roll, pitch, yaw)))
    T = np.zeros(x.shape + (4, 4))
    T[..., :3, :3] = rotation_from_rpy(roll, pitch, yaw)
    T[..., 0, 3] = x
    T[..., 1, 3] = y
    T[..., 2, 3] = z
    T[..., 3, 3] = 1.0
    return T


def rpy_from_rotation(R) -> np.ndarray:
    """Angles ``(..., 3)`` = (roll, pitch, yaw) with ``R = Rz(yaw) Ry(pitch) Rx(roll)``, pitch in [-pi/2, pi/2].

    ``pitch = -asin(R20)``, ``roll = atan2(R21, R22)``, ``yaw = atan2(R10, R00)`` (at ``|pitch| = pi/2`` only
    ``yaw -+ roll`` is determined).
    """
    R = _f64(R)
    pitch = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def xyzrpy_from_se3(T) -> np.ndarray:
    """``(..., 6)`` = (x, y, z, roll, pitch, yaw) of poses ``T: (..., 4, 4)``: the inverse of
    :func:`se3_from_xyzrpy`."""
    T = _f64(T)
    return np.concatenate([T[..., :3, 3], rpy_from_rotation(T[..., :3, :3])], axis=-1)


def canonical_quaternion(q) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` normalised and flipped onto the ``w >= 0`` hemisphere."""
    q = _f64(q)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm == 0) or not np.all(np.isfinite(norm)):
        raise ValueError(f"quaternions must be finite and non-zero; got norms {norm[..., 0]}")
    q = q / norm
    return np.where(q[..., :1] < 0, -q, q)


def matrix_to_quaternion(R) -> np.ndarray:
    """Quaternions ``(w, x, y, z)``, ``w >= 0``, of rotation matrices ``R: (..., 3, 3)`` -> ``(..., 4)``.

    Shepperd's method: of the four candidate formulas (led by ``4w^2 = 1 + tr R`` or ``4x^2 = 1 + R00 - R11 - R22``,
    and so on) each element uses the one whose leading square is largest, which keeps the division well conditioned.
    """
    R = _f64(R)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrices must have shape (..., 3, 3); got {R.shape}")
    r00, r01, r02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    r10, r11, r12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    r20, r21, r22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # Four times the squares of w, x, y, z.
    squares = np.stack(
        [1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22, 1 - r00 - r11 + r22], axis=-1
    )
    # Row k: the quaternion scaled by 4 * q_k (so entry k is 4 q_k^2).
    candidates = np.stack(
        [
            np.stack([squares[..., 0], r21 - r12, r02 - r20, r10 - r01], axis=-1),
            np.stack([r21 - r12, squares[..., 1], r10 + r01, r02 + r20], axis=-1),
            np.stack([r02 - r20, r10 + r01, squares[..., 2], r21 + r12], axis=-1),
            np.stack([r10 - r01, r20 + r02, r21 + r12, squares[..., 3]], axis=-1),
        ],
        axis=-2,
    )
    best = np.argmax(squares, axis=-1)
    q = np.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    return canonical_quaternion(q)


def quaternion_to_matrix(q) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of quaternions ``q: (..., 4)`` = ``(w, x, y, z)`` (normalised first)."""
    q = canonical_quaternion(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def qlog(q) -> np.ndarray:
    """Log-quaternion ``(..., 3)`` of ``q: (..., 4)``: ``log q = v / |v| * atan2(|v|, w)`` after ``w >= 0``.

    With ``w >= 0`` this equals ``v / |v| * acos(w)`` (the MapNet/PointLoc target); ``atan2`` keeps it accurate near
    the identity. The length of ``log q`` is half the rotation angle, in ``[0, pi/2]``.
    """
    q = canonical_quaternion(q)
    w, v = q[..., :1], q[..., 1:]
    vnorm = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = np.arctan2(vnorm, w)
    # angle / |v| -> 1 as |v| -> 0 (w -> 1).
    scale = np.where(vnorm > _SMALL, angle / np.maximum(vnorm, _SMALL), 1.0)
    return v * scale


def qexp(u) -> np.ndarray:
    """Quaternion ``(..., 4)`` of a log-quaternion ``u: (..., 3)``: ``(cos|u|, u / |u| sin|u|)``, then ``w >= 0``."""
    u = _f64(u)
    if u.shape[-1] != 3:
        raise ValueError(f"log-quaternions must have shape (..., 3); got {u.shape}")
    n = np.linalg.norm(u, axis=-1, keepdims=True)
    sinc = np.where(n > _SMALL, np.sin(n) / np.maximum(n, _SMALL), 1.0)
    return canonical_quaternion(np.concatenate([np.cos(n), u * sinc], axis=-1))


def quaternion_multiply(a, b) -> np.ndarray:
    """Hamilton product ``a b`` of quaternions ``(..., 4)`` ``(w, x, y, z)`` (broadcast): the rotation ``R_a R_b``."""
    a, b = _f64(a), _f64(b)
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    w = aw * bw - np.sum(av * bv, axis=-1, keepdims=True)
    v = aw * bv + bw * av + np.cross(av, bv)
    return np.concatenate([w, v], axis=-1)


def quaternion_conjugate(q) -> np.ndarray:
    """``(w, -x, -y, -z)``: the inverse rotation of a unit quaternion ``(..., 4)``."""
    q = _f64(q)
    return np.concatenate([q[..., :1], -q[..., 1:]], axis=-1)


def heading_gap_reference(R) -> np.ndarray:
    """A reference rotation ``q_ref (4,)`` that moves the log-quaternion's cut onto the least-used heading of ``R``.

    ``R: (M, 3, 3)`` are the training poses' rotations (sensor to world). Each is split as ``R_i = Rz(psi_i) S_i``
    with ``psi_i = atan2(R_i[1, 0], R_i[0, 0])`` the heading of the sensor's x axis in the world's x-y plane and
    ``S_i`` the rest (mounting, roll, pitch); ``S`` is the rotation nearest to the mean of the ``S_i`` (the polar
    factor of their sum). The headings, sorted around the circle, leave a largest gap with middle ``psi_cut``;
    the reference is ``R_ref = Rz(psi_cut - pi) S``. Then

        R_ref^T R_i = S^T Rz(psi_i - psi_cut + pi) S_i,

    which for ``S_i = S`` is a turn by ``psi_i - psi_cut + pi`` about ``S^T z``: a half turn, where the target
    ``log q`` jumps between ``+-(pi/2) n``, exactly when ``psi_i = psi_cut``, the heading farthest from every
    training heading. (With the world frame as reference the cut is at ``psi = 180 deg``, which a route through a
    street grid drives.) Returned on the ``w >= 0`` hemisphere; the identity when ``R`` is empty.
    """
    R = _f64(R)
    if R.ndim != 3 or R.shape[1:] != (3, 3):
        raise ValueError(f"rotations must have shape (M, 3, 3); got {R.shape}")
    if len(R) == 0:
        return np.array([1.0, 0.0, 0.0, 0.0])
    psi = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    u, _, vt = np.linalg.svd((rotation_from_rpy(0.0, 0.0, -psi) @ R).sum(axis=0))
    S = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    headings = np.sort(np.mod(psi, 2 * np.pi))
    gaps = np.diff(np.concatenate([headings, headings[:1] + 2 * np.pi]))
    k = int(np.argmax(gaps))
    cut = headings[k] + gaps[k] / 2
    return matrix_to_quaternion(rotation_from_rpy(0.0, 0.0, cut - np.pi) @ S)


def rotation_target(R, q_ref) -> np.ndarray:
    """The network's rotation target ``log(q_ref^-1 q(R))`` ``(..., 3)`` of rotations ``R: (..., 3, 3)``."""
    return qlog(quaternion_multiply(quaternion_conjugate(canonical_quaternion(q_ref)), matrix_to_quaternion(R)))


def rotation_from_target(u, q_ref) -> np.ndarray:
    """The world rotation ``q_ref exp(u)`` ``(..., 4)``, ``w >= 0``, of predicted targets ``u: (..., 3)``."""
    return canonical_quaternion(quaternion_multiply(canonical_quaternion(q_ref), qexp(u)))


def slerp(q0, q1, fraction) -> np.ndarray:
    """Spherical linear interpolation ``(..., 4)`` from ``q0`` (fraction 0) to ``q1`` (fraction 1).

    ``q1`` is flipped when ``<q0, q1> < 0`` so the path is the short arc; then
    ``q = sin((1 - f) a) / sin a * q0 + sin(f a) / sin a * q1`` with ``cos a = <q0, q1>`` (linear when ``a -> 0``).
    """
    q0, q1 = canonical_quaternion(q0), canonical_quaternion(q1)
    f = _f64(fraction)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.clip(np.abs(dot), 0.0, 1.0)
    a = np.arccos(dot)
    sin_a = np.sin(a)
    near = sin_a < 1e-9
    safe = np.where(near, 1.0, sin_a)
    w0 = np.where(near, 1 - f, np.sin((1 - f) * a) / safe)
    w1 = np.where(near, f, np.sin(f * a) / safe)
    return canonical_quaternion(w0 * q0 + w1 * q1)


def interpolate_poses(times, poses, query) -> tuple[np.ndarray, np.ndarray]:
    """Poses at ``query`` times, linear in position and slerp in rotation between the bracketing samples.

    times: (M,) strictly increasing; poses: (M, 4, 4); query: (Q,). Returns ``(inside, T)``: ``inside: (Q,) bool``
    marks the queries within ``[times[0], times[-1]]`` and ``T: (inside.sum(), 4, 4)`` their poses, in query order.
    The fraction is the real division ``(t - t0) / (t1 - t0)``.
    """
    times = np.asarray(times)
    query = np.asarray(query)
    poses = _f64(poses)
    if times.ndim != 1 or len(times) < 2:
        raise ValueError(f"need at least two pose samples to interpolate; got times of shape {times.shape}")
    if np.any(np.diff(times) <= 0):
        bad = int(np.argmax(np.diff(times) <= 0))
        raise ValueError(f"pose times must increase strictly; sample {bad + 1} ({times[bad + 1]}) follows {times[bad]}")
    inside = (query >= times[0]) & (query <= times[-1])
    qt = query[inside]
    # Right bracket index in [1, M-1]: t0 = times[i-1] <= t <= times[i] = t1.
    i = np.clip(np.searchsorted(times, qt, side="right"), 1, len(times) - 1)
    t0, t1 = times[i - 1], times[i]
    # Differences first (int64 microseconds stay exact), then the real division.
    frac = (qt - t0).astype(np.float64) / (t1 - t0).astype(np.float64)
    p0, p1 = poses[i - 1], poses[i]
    T = np.zeros((len(qt), 4, 4))
    T[:, :3, 3] = p0[:, :3, 3] + frac[:, None] * (p1[:, :3, 3] - p0[:, :3, 3])
    q = slerp(matrix_to_quaternion(p0[:, :3, :3]), matrix_to_quaternion(p1[:, :3, :3]), frac)
    T[:, :3, :3] = quaternion_to_matrix(q)
    T[:, 3, 3] = 1.0
    return inside, T


def rotation_error_deg(q1, q2) -> np.ndarray:
    """Angle ``(...)`` in degrees of the rotation between unit quaternions ``q1, q2: (..., 4)``: ``2 acos(|<q1,q2>|)``.

    Evaluated as ``4 atan2(|q1 - s q2|, |q1 + s q2|)`` with ``s = sign <q1, q2>``, which equals the definition and
    stays accurate for small angles, where ``acos`` near 1 loses half the digits.
    """
    q1, q2 = canonical_quaternion(q1), canonical_quaternion(q2)
    s = np.where(np.sum(q1 * q2, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    diff = np.linalg.norm(q1 - s * q2, axis=-1)
    total = np.linalg.norm(q1 + s * q2, axis=-1)
    return np.degrees(4.0 * np.arctan2(diff, total))


def translation_error(t1, t2) -> np.ndarray:
    """Euclidean distance ``(...)`` between translations ``t1, t2: (..., 3)``."""
    return np.linalg.norm(_f64(t1) - _f64(t2), axis=-1)
