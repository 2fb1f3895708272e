"""Quaternion and vector math against scipy's Rotation as the oracle."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from flightmath import quaternion as Q
from flightmath import vectors as V

finite = st.floats(-1.0, 1.0, allow_nan=False)
quats = st.tuples(finite, finite, finite, finite).filter(
    lambda t: sum(x * x for x in t) > 1e-3).map(lambda t: np.array(t) / np.linalg.norm(t))
vecs = st.tuples(*[st.floats(-10, 10, allow_nan=False)] * 3).map(np.array)
angles = st.floats(-math.pi, math.pi, allow_nan=False)


def oracle(q):
    return Rotation.from_quat(q, scalar_first=True)


@settings(max_examples=200, deadline=None)
@given(quats, quats)
def test_product_matches_composition(p, q):
    expected = (oracle(p) * oracle(q)).as_matrix()
    np.testing.assert_allclose(Q.to_matrix(Q.mul(p, q)), expected, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(quats, vecs)
def test_rotate_and_inverse(q, v):
    np.testing.assert_allclose(Q.rotate(q, v), oracle(q).apply(v), atol=1e-10)
    np.testing.assert_allclose(Q.rotate_inv(q, v), oracle(q).inv().apply(v), atol=1e-10)
    np.testing.assert_allclose(Q.to_matrix(q), oracle(q).as_matrix(), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(quats)
def test_inverse_and_conjugate(q):
    np.testing.assert_allclose(Q.mul(q, Q.inv(q)), [1, 0, 0, 0], atol=1e-12)
    scaled = 3.0 * q
    np.testing.assert_allclose(Q.mul(scaled, Q.inv(scaled)), [1, 0, 0, 0], atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(quats)
def test_matrix_round_trip(q):
    back = Q.from_matrix(oracle(q).as_matrix())
    assert abs(np.dot(back, q)) == pytest.approx(1.0, abs=1e-9)  # q and -q: one rotation
    assert back[0] >= 0.0


@settings(max_examples=200, deadline=None)
@given(angles, st.floats(-1.5, 1.5), angles)
def test_euler_matches_scipy_zyx(roll, pitch, yaw):
    q = Q.from_euler(roll, pitch, yaw)
    ref = Rotation.from_euler("ZYX", [yaw, pitch, roll])
    np.testing.assert_allclose(Q.to_matrix(q), ref.as_matrix(), atol=1e-12)
    diff = np.asarray(Q.to_euler(q)) - [roll, pitch, yaw]
    np.testing.assert_allclose(np.angle(np.exp(1j * diff)), 0.0, atol=1e-9)  # modulo 2 pi


def test_thesis_simulation_1_initial_quaternion():
    """(5.1.1) prints Q(0) = (0.5135, 0.5503, 0.0751, 0.6541) for 60, -40, 80 deg."""
    q = Q.from_euler(*np.radians([60.0, -40.0, 80.0]))
    np.testing.assert_allclose(q, [0.5135, 0.5503, 0.0751, 0.6541], atol=1e-4)


@settings(max_examples=200, deadline=None)
@given(vecs)
def test_exponential_and_log_match_rotvec(rv):
    np.testing.assert_allclose(Q.to_matrix(Q.from_rotvec(rv)),
                               Rotation.from_rotvec(rv).as_matrix(), atol=1e-12)
    if np.linalg.norm(rv) < math.pi - 1e-6:
        np.testing.assert_allclose(Q.to_rotvec(Q.from_rotvec(rv)), rv, atol=1e-9)


def test_exponential_exact_for_tiny_angles():
    rv = np.array([1e-9, -2e-9, 3e-9])
    np.testing.assert_allclose(Q.from_rotvec(rv)[1:], rv / 2, rtol=1e-12)


@settings(max_examples=100, deadline=None)
@given(quats, vecs, st.floats(1e-4, 0.5))
def test_integrate_is_exact_for_constant_rate(q, omega, dt):
    """A constant body rate for dt is the body-frame rotation exp(omega dt)."""
    expected = oracle(q) * Rotation.from_rotvec(omega * dt)
    np.testing.assert_allclose(Q.to_matrix(Q.integrate(q, omega, dt)), expected.as_matrix(),
                               atol=1e-10)


def test_integrate_matches_kinematics_by_finite_difference():
    """dq/dt = 1/2 q (x) (0, omega) (2.28), checked by a central difference."""
    q = Q.from_euler(0.3, -0.2, 1.0)
    omega = np.array([0.7, -1.1, 0.4])
    h = 1e-6
    dq = (Q.integrate(q, omega, h) - Q.integrate(q, omega, -h)) / (2 * h)
    expected = 0.5 * Q.mul(q, np.array([0.0, *omega]))
    np.testing.assert_allclose(dq, expected, atol=1e-8)


def test_error_vector_takes_the_short_way():
    """A 350 deg yaw error is a 10 deg error the other way."""
    q_d = Q.identity()
    q_est = Q.from_euler(0.0, 0.0, math.radians(350.0))
    err = Q.error_vector(q_d, q_est)
    assert err[2] == pytest.approx(-math.sin(math.radians(5.0)), abs=1e-12)
    # The sign of the quaternion does not matter.
    np.testing.assert_allclose(Q.error_vector(q_d, -q_est), err, atol=1e-15)
    np.testing.assert_allclose(Q.error_vector(-q_d, q_est), err, atol=1e-15)


@settings(max_examples=100, deadline=None)
@given(vecs, vecs)
def test_vectors_against_numpy(a, b):
    np.testing.assert_allclose(V.cross(a, b), np.cross(a, b), atol=1e-9)
    np.testing.assert_allclose(V.skew(a) @ b, np.cross(a, b), atol=1e-9)
    np.testing.assert_allclose(V.vee(V.skew(a)), a, atol=1e-12)
    np.testing.assert_allclose(V.proj_perp(a) @ b, V.proj_perp_apply(a, b), atol=1e-9)
    # pi(a) b is orthogonal to a and pi(a) a = 0.
    assert abs(np.dot(V.proj_perp(a) @ b, a)) < 1e-6 * (1 + np.linalg.norm(a) ** 3 * np.linalg.norm(b))
    np.testing.assert_allclose(V.proj_perp(a) @ a, 0, atol=1e-9)


def test_tangent_projection_and_saturation():
    p = np.array([0.0, 0.6, 0.8])
    np.testing.assert_allclose(V.proj_tangent(p) @ p, 0, atol=1e-15)
    x = np.array([3.0, 4.0, 0.0])
    np.testing.assert_allclose(V.sat(x, 1.0), [0.6, 0.8, 0.0])
    np.testing.assert_allclose(V.sat(x, 10.0), x)


def test_unit_or_none_refuses_what_is_not_an_attitude():
    from flightmath.quaternion import NORM_TOLERANCE_SETPOINT, unit_or_none
    for bad in (None, [1, 0, 0], [np.nan, 0, 0, 1], [np.inf, 0, 0, 0], [0, 0, 0, 0], "abcd"):
        assert unit_or_none(bad) is None, bad
    # The tolerance is on the norm: 1.0009 passes the setpoint check, 1.0011 does not.
    assert unit_or_none([1.0009, 0, 0, 0], NORM_TOLERANCE_SETPOINT) is not None
    assert unit_or_none([1.0011, 0, 0, 0], NORM_TOLERANCE_SETPOINT) is None
    # Without a tolerance any non-zero norm is a direction; the result has norm 1.
    q = unit_or_none([0, 3.0, 0, 4.0], tolerance=None)
    assert np.allclose(q, [0, 0.6, 0, 0.8])
