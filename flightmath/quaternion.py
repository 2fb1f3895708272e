"""Unit quaternions, scalar first ``(w, x, y, z)``, Hamilton product.

``q`` rotates body (FRD) vectors into the inertial (NED) frame:
``rotate(q, v_body) == to_matrix(q) @ v_body``.  Composition follows the
matrices: ``to_matrix(mul(p, q)) == to_matrix(p) @ to_matrix(q)``.

Body angular velocity ``Omega`` drives ``dq/dt = 1/2 q (x) (0, Omega)`` (thesis
2.28); its exact discretisation for a rate held constant over ``dt`` is
``q_next = q (x) exp(Omega dt)`` (4.5)-(4.6), implemented by :func:`integrate`.

Roll, pitch, yaw are the aerospace Z-Y-X (yaw, then pitch, then roll) angles:
``R = Rz(yaw) Ry(pitch) Rx(roll)``, as MAVLink's ATTITUDE message uses them.

Every function takes and returns float64 numpy arrays and is compiled with
numba so that the firmware tick and the physics can call it cheaply.
"""
import math

import numpy as np

from ._jit import njit


@njit(cache=True)
def mul(p, q):
    """Hamilton product ``p (x) q``."""
    pw, px, py, pz = p[0], p[1], p[2], p[3]
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    out = np.empty(4)
    out[0] = pw * qw - px * qx - py * qy - pz * qz
    out[1] = pw * qx + px * qw + py * qz - pz * qy
    out[2] = pw * qy - px * qz + py * qw + pz * qx
    out[3] = pw * qz + px * qy - py * qx + pz * qw
    return out


@njit(cache=True)
def conj(q):
    """Conjugate; the inverse of a unit quaternion."""
    out = np.empty(4)
    out[0] = q[0]
    out[1] = -q[1]
    out[2] = -q[2]
    out[3] = -q[3]
    return out


@njit(cache=True)
def inv(q):
    """Inverse of any non-zero quaternion."""
    n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
    return conj(q) / n2


@njit(cache=True)
def normalize(q):
    """Unit quaternion in the direction of ``q``."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return q / n


@njit(cache=True)
def canonical(q):
    """The same rotation with ``w >= 0`` (q and -q are one rotation)."""
    if q[0] < 0.0:
        return -q
    return q.copy()


@njit(cache=True)
def rotate(q, v):
    """``R(q) v``: a body vector expressed in the inertial frame."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    # v + 2 w (u x v) + 2 u x (u x v), u = vector part; valid for unit q.
    tx = 2.0 * (y * v[2] - z * v[1])
    ty = 2.0 * (z * v[0] - x * v[2])
    tz = 2.0 * (x * v[1] - y * v[0])
    out = np.empty(3)
    out[0] = v[0] + w * tx + (y * tz - z * ty)
    out[1] = v[1] + w * ty + (z * tx - x * tz)
    out[2] = v[2] + w * tz + (x * ty - y * tx)
    return out


@njit(cache=True)
def rotate_inv(q, v):
    """``R(q)^T v``: an inertial vector expressed in the body frame."""
    return rotate(conj(q), v)


@njit(cache=True)
def from_rotvec(rv):
    """``exp(rv)``: rotation by ``|rv|`` about ``rv / |rv|``, exact for any angle."""
    angle = math.sqrt(rv[0] * rv[0] + rv[1] * rv[1] + rv[2] * rv[2])
    half = 0.5 * angle
    # sin(half)/angle, with its Taylor series near zero so tiny rates stay exact.
    if angle < 1e-6:
        k = 0.5 - angle * angle / 48.0
    else:
        k = math.sin(half) / angle
    out = np.empty(4)
    out[0] = math.cos(half)
    out[1] = k * rv[0]
    out[2] = k * rv[1]
    out[3] = k * rv[2]
    return out


@njit(cache=True)
def to_rotvec(q):
    """``log(q)`` as a rotation vector with angle in ``[0, pi]``."""
    qc = canonical(q)
    s = math.sqrt(qc[1] * qc[1] + qc[2] * qc[2] + qc[3] * qc[3])
    angle = 2.0 * math.atan2(s, qc[0])
    out = np.empty(3)
    if s < 1e-12:
        k = 2.0 / qc[0]  # angle ~ 2 s / w
    else:
        k = angle / s
    out[0] = k * qc[1]
    out[1] = k * qc[2]
    out[2] = k * qc[3]
    return out


@njit(cache=True)
def integrate(q, omega_body, dt):
    """Exact attitude update for a body rate held over ``dt`` (4.5)-(4.6).

    ``exp(dt/2 A(Omega)) q`` of (4.5) is right-multiplication by
    ``exp(Omega dt)``; the result is renormalised so rounding cannot drift.
    """
    return normalize(mul(q, from_rotvec(omega_body * dt)))


@njit(cache=True, inline="always")
def matrix_elements(w, x, y, z):
    """The nine entries of ``R(q)``, row by row, as scalars (for kernels that
    must not allocate; numba inlines this)."""
    return (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
            2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
            2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))


@njit(cache=True)
def to_matrix(q):
    """Rotation matrix ``R(q)`` (body to inertial) of a unit quaternion."""
    e = matrix_elements(q[0], q[1], q[2], q[3])
    r = np.empty((3, 3))
    r[0, 0], r[0, 1], r[0, 2] = e[0], e[1], e[2]
    r[1, 0], r[1, 1], r[1, 2] = e[3], e[4], e[5]
    r[2, 0], r[2, 1], r[2, 2] = e[6], e[7], e[8]
    return r


@njit(cache=True)
def from_matrix(r):
    """Unit quaternion (``w >= 0``) of a rotation matrix (Shepperd's method)."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    out = np.empty(4)
    # Pick the largest of 4w^2, 4x^2, 4y^2, 4z^2 to divide by: no cancellation.
    if tr >= r[0, 0] and tr >= r[1, 1] and tr >= r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + tr)
        out[0] = 0.25 * s
        out[1] = (r[2, 1] - r[1, 2]) / s
        out[2] = (r[0, 2] - r[2, 0]) / s
        out[3] = (r[1, 0] - r[0, 1]) / s
    elif r[0, 0] >= r[1, 1] and r[0, 0] >= r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        out[0] = (r[2, 1] - r[1, 2]) / s
        out[1] = 0.25 * s
        out[2] = (r[0, 1] + r[1, 0]) / s
        out[3] = (r[0, 2] + r[2, 0]) / s
    elif r[1, 1] >= r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        out[0] = (r[0, 2] - r[2, 0]) / s
        out[1] = (r[0, 1] + r[1, 0]) / s
        out[2] = 0.25 * s
        out[3] = (r[1, 2] + r[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        out[0] = (r[1, 0] - r[0, 1]) / s
        out[1] = (r[0, 2] + r[2, 0]) / s
        out[2] = (r[1, 2] + r[2, 1]) / s
        out[3] = 0.25 * s
    return canonical(normalize(out))


@njit(cache=True)
def from_euler(roll, pitch, yaw):
    """Quaternion of Z-Y-X angles: ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    out = np.empty(4)
    out[0] = cr * cp * cy + sr * sp * sy
    out[1] = sr * cp * cy - cr * sp * sy
    out[2] = cr * sp * cy + sr * cp * sy
    out[3] = cr * cp * sy - sr * sp * cy
    return out


@njit(cache=True)
def to_euler(q):
    """``(roll, pitch, yaw)`` in radians; pitch in ``[-pi/2, pi/2]``."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    out = np.empty(3)
    out[0] = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    s = min(1.0, max(-1.0, s))  # rounding can push |s| past 1 at +-90 deg
    out[1] = math.asin(s)
    out[2] = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return out


@njit(cache=True)
def error_vector(q_desired, q_estimate):
    """Vector part of ``Q_d^-1 (x) Q_hat`` in the hemisphere ``q~0 >= 0``.

    The attitude law (4.10) drives this to zero.  ``q~`` and ``-q~`` are the
    same rotation error; taking the representative with a non-negative scalar
    part makes the controller turn the short way (a 350 deg yaw error turns
    10 deg) and removes the unwinding a fixed sign would cause.
    """
    e = mul(conj(q_desired), q_estimate)
    if e[0] < 0.0:
        return -e[1:]
    return e[1:].copy()


def identity():
    """The identity rotation."""
    return np.array([1.0, 0.0, 0.0, 0.0])


# How far from 1 a quaternion's norm may be before it is not an attitude.
# A MAVLink sender normalises in float32 (error ~1e-7); 1e-3 refuses what
# was never normalised.  Telemetry read back and interpolated (slerp of float32
# samples, Rerun logging) is given the looser NORM_TOLERANCE_TELEMETRY.
NORM_TOLERANCE_SETPOINT = 1e-3
NORM_TOLERANCE_TELEMETRY = 0.05


def unit_or_none(q, tolerance: float | None = NORM_TOLERANCE_TELEMETRY):
    """``q`` as a float64 unit quaternion, or None when it is not an attitude:
    missing, not four numbers, not finite, zero, or (``tolerance`` given) a norm
    more than ``tolerance`` from 1.  ``tolerance=None`` accepts any non-zero
    norm (a direction to draw, not a value to trust).  Plain Python: called on
    messages and log rows, never inside a kernel."""
    if q is None:
        return None
    try:
        q = np.asarray(q, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return None
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        return None
    n = float(np.linalg.norm(q))
    if n < 1e-6 or (tolerance is not None and abs(n - 1.0) > tolerance):
        return None
    return q / n
