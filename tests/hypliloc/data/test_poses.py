import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hypliloc.data import poses as P

angle = st.floats(-np.pi, np.pi, allow_nan=False)


def random_quaternions(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return P.canonical_quaternion(q)


def test_rpy_known_values():
    # yaw of 90 degrees maps x to y.
    R = P.rotation_from_rpy(0.0, 0.0, np.pi / 2)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    # roll of 90 degrees maps y to z; pitch of 90 degrees maps z to x.
    np.testing.assert_allclose(P.rotation_from_rpy(np.pi / 2, 0, 0) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(P.rotation_from_rpy(0, np.pi / 2, 0) @ [0, 0, 1], [1, 0, 0], atol=1e-15)


@given(angle, angle, angle)
def test_rpy_order_is_z_y_x(r, p, y):
    def rx(a):
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    def ry(a):
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    def rz(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    np.testing.assert_allclose(P.rotation_from_rpy(r, p, y), rz(y) @ ry(p) @ rx(r), atol=1e-14)


def test_se3_shape_and_translation():
    T = P.se3_from_xyzrpy(np.arange(5.0), 2.0, 3.0, 0.1, 0.2, 0.3)
    assert T.shape == (5, 4, 4) and T.dtype == np.float64
    np.testing.assert_array_equal(T[:, :3, 3], np.stack([np.arange(5.0), np.full(5, 2.0), np.full(5, 3.0)], -1))
    np.testing.assert_array_equal(T[:, 3], np.tile([0, 0, 0, 1.0], (5, 1)))


def test_quaternion_known_values():
    # 90 degrees about z: q = (cos 45, 0, 0, sin 45).
    q = P.matrix_to_quaternion(P.rotation_from_rpy(0, 0, np.pi / 2))
    np.testing.assert_allclose(q, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-15)
    # 180 degrees about x: w = 0 (exercises a non-w Shepperd branch).
    q = P.matrix_to_quaternion(np.diag([1.0, -1.0, -1.0]))
    np.testing.assert_allclose(np.abs(q), [0, 1, 0, 0], atol=1e-15)


def test_quaternion_round_trip_and_hemisphere():
    q = random_quaternions(2000)
    R = P.quaternion_to_matrix(q)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)
    q2 = P.matrix_to_quaternion(R)
    assert np.all(q2[:, 0] >= 0)
    np.testing.assert_allclose(q2, q, atol=1e-13)
    # q and -q are the same rotation and map to one representative.
    np.testing.assert_allclose(P.matrix_to_quaternion(P.quaternion_to_matrix(-q)), q, atol=1e-13)


def test_qlog_known_values_and_round_trip():
    # A rotation of angle a about axis n has log q = n * a / 2.
    axis = np.array([0.0, 0.6, 0.8])
    a = 1.2
    q = np.concatenate([[np.cos(a / 2)], np.sin(a / 2) * axis])
    np.testing.assert_allclose(P.qlog(q), axis * a / 2, atol=1e-15)
    np.testing.assert_allclose(P.qlog(-q), axis * a / 2, atol=1e-15)
    np.testing.assert_array_equal(P.qlog([1.0, 0, 0, 0]), [0.0, 0, 0])
    qs = random_quaternions(2000, seed=1)
    np.testing.assert_allclose(P.qexp(P.qlog(qs)), qs, atol=1e-13)
    assert np.all(np.linalg.norm(P.qlog(qs), axis=-1) <= np.pi / 2 + 1e-12)
    # Tiny rotations: the series branch keeps exp(log) exact.
    tiny = P.canonical_quaternion([1.0, 1e-14, -2e-14, 3e-14])
    np.testing.assert_allclose(P.qexp(P.qlog(tiny)), tiny, atol=1e-16)


def test_qexp_rejects_wrong_shape():
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        P.qexp(np.zeros(4))


def test_slerp_endpoints_midpoint_and_short_arc():
    q0 = np.array([1.0, 0, 0, 0])
    q1 = P.matrix_to_quaternion(P.rotation_from_rpy(0, 0, 1.0))
    np.testing.assert_allclose(P.slerp(q0, q1, 0.0), q0, atol=1e-15)
    np.testing.assert_allclose(P.slerp(q0, q1, 1.0), q1, atol=1e-15)
    mid = P.slerp(q0, q1, 0.25)
    np.testing.assert_allclose(mid, P.matrix_to_quaternion(P.rotation_from_rpy(0, 0, 0.25)), atol=1e-15)
    # -q1 is the same rotation: slerp must take the short arc anyway.
    np.testing.assert_allclose(P.slerp(q0, -q1, 0.25), mid, atol=1e-15)
    # Identical endpoints (sin a = 0) stay put.
    np.testing.assert_allclose(P.slerp(q1, q1, 0.3), q1, atol=1e-15)


def test_interpolate_poses_real_fraction():
    times = np.array([1_000_000, 2_000_000, 4_000_000], dtype=np.int64)
    poses = P.se3_from_xyzrpy([0.0, 10.0, 30.0], 0.0, 0.0, 0.0, 0.0, [0.0, 0.4, 0.0])
    query = np.array([500_000, 1_250_000, 2_000_000, 3_000_000, 4_000_000, 4_000_001])
    inside, T = P.interpolate_poses(times, poses, query)
    np.testing.assert_array_equal(inside, [False, True, True, True, True, False])
    np.testing.assert_allclose(T[:, 0, 3], [2.5, 10.0, 20.0, 30.0], atol=1e-12)
    yaw = np.arctan2(T[:, 1, 0], T[:, 0, 0])
    np.testing.assert_allclose(yaw, [0.1, 0.4, 0.2, 0.0], atol=1e-12)


def test_interpolate_poses_rejects_unsorted():
    with pytest.raises(ValueError, match="increase strictly"):
        P.interpolate_poses([0, 2, 2], np.tile(np.eye(4), (3, 1, 1)), [1])


def test_rotation_error_known_values():
    q0 = np.array([1.0, 0, 0, 0])
    for deg in (0.0, 1e-6, 0.5, 30.0, 179.0):
        q = P.matrix_to_quaternion(P.rotation_from_rpy(np.radians(deg), 0, 0))
        np.testing.assert_allclose(P.rotation_error_deg(q0, q), deg, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(P.rotation_error_deg(q0, -q), deg, rtol=1e-9, atol=1e-12)
    # Matches the literal definition 2 acos(|<q1, q2>|) away from 0.
    a, b = random_quaternions(100, 2), random_quaternions(100, 3)
    ref = np.degrees(2 * np.arccos(np.abs(np.sum(a * b, -1))))
    np.testing.assert_allclose(P.rotation_error_deg(a, b), ref, atol=1e-9)


def test_translation_error():
    np.testing.assert_allclose(P.translation_error([[0, 0, 0], [1, 2, 2]], [[3, 4, 0], [1, 2, 2]]), [5.0, 0.0])


def test_canonical_rejects_zero():
    with pytest.raises(ValueError, match="non-zero"):
        P.canonical_quaternion([0.0, 0, 0, 0])


@given(angle, st.floats(-1.5, 1.5), angle)
def test_rpy_round_trip(r, p, y):
    T = P.se3_from_xyzrpy(1.0, -2.0, 3.0, r, p, y)
    v = P.xyzrpy_from_se3(T)
    np.testing.assert_allclose(P.se3_from_xyzrpy(*v), T, atol=1e-12)
    np.testing.assert_allclose(v[4], p, atol=1e-12)
