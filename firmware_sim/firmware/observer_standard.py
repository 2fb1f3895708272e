"""Standard explicit complementary filter (Mahony et al. 2008; thesis 4.1).

    sigma_R = k1 v1_B x R^T v1_I + k2 v2_B x R^T v2_I                   (4.1)
    b'      = -kI sigma_R
    q'      = 1/2 q (x) (0, Omega_y - b + sigma_R)

with ``v1`` the gravity direction (``v1_B = -a_B/|a_B|``, ``v1_I = e3``) and
``v2`` the magnetic field direction (``v2_B = m_B/|m_B|``,
``v2_I = m_I/|m_I|``).  Both corrections act on all three axes, which is why a
magnetic disturbance tilts this filter's roll and pitch and not the
conditioned observer's.  Discretised with the same exact exponential.
"""
from __future__ import annotations

import numpy as np

from flightmath._jit import njit
from flightmath.quaternion import integrate, rotate_inv
from flightmath.vectors import cross, norm

_E3 = np.array([0.0, 0.0, 1.0])
_MIN_NORM = 1e-9


@njit(cache=True)
def standard_step(q, bias, gyro, accel, mag, m_ref_unit, dt, k1, k2, ki):
    """One filter update; returns ``(q, bias)``.  ``m_ref_unit`` = ``m_I/|m_I|``."""
    sigma_r = np.zeros(3)
    a_norm = norm(accel)
    if a_norm > _MIN_NORM:
        sigma_r = sigma_r + k1 * cross(-accel / a_norm, rotate_inv(q, _E3))
    m_norm = norm(mag)
    if m_norm > _MIN_NORM:
        sigma_r = sigma_r + k2 * cross(mag / m_norm, rotate_inv(q, m_ref_unit))
    q_next = integrate(q, gyro - bias + sigma_r, dt)
    b_next = bias - dt * ki * sigma_r
    return q_next, b_next
