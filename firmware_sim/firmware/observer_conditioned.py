"""Conditioned attitude observer (Hua et al. 2013; thesis 4.2-4.4, 4.7).

Measurements: gyro ``Omega_y`` (rad/s), accelerometer specific force ``a_B``
(m/s^2), magnetometer ``m_B`` (any unit, calibrated).  References: ``u_I = e3``
and the local field ``m_I`` (NED).

    u_B = -a_B/|a_B|,                 u^_B = R^T u_I                     (4.3)
    v_B = pi(u_B) m_B / |pi(u_B) m_B|, v^_B = R^T v_I,
    v_I = pi(u_I) m_I / |pi(u_I) m_I|, pi(x) = |x|^2 I - x x^T
    sigma_R = k1 u_B x u^_B + k2 u^_B u^_B^T (v_B x v^_B)               (4.2)
    sigma_b = -k3 u_B x u^_B - k4 v_B x v^_B
    q_{k+1} = q_k (x) exp((Omega_y - b + sigma_R) T)                     (4.5)-(4.7)
    b_{k+1} = b_k + T(-kb b_k + kb sat_Delta(b_k) + sigma_b)             (4.7)

Why it is "conditioned": the magnetometer term of ``sigma_R`` is projected
onto ``u^_B`` (the estimated vertical), so a magnetic disturbance can only turn
the estimate about the vertical: roll and pitch do not see it (property 4).

Deviation from the thesis's (4.3), on purpose: ``u_B`` and ``v_B`` are
normalised by their own length rather than by ``g`` and ``|pi(u_I) m_I|``.
On a vibrating airframe ``|a_B|/g`` swings well away from 1, and a 0.3 G
disturbance makes ``|v_B|`` several times 1; unit vectors keep
``|sigma_b| <= k3 + k4``, so property 5, ``|b^| <= Delta + (k3 + k4)/kb``,
holds for every input, not only for ideal ones.  The direction information,
which is all either vector carries about attitude, is unchanged.
"""
from __future__ import annotations

import numpy as np

from flightmath._jit import njit
from flightmath.quaternion import integrate, rotate_inv
from flightmath.vectors import cross, dot, norm, proj_perp_apply, sat

_E3 = np.array([0.0, 0.0, 1.0])
_MIN_NORM = 1e-9


@njit(cache=True)
def horizontal_reference(mag_ref_ned):
    """``v_I``: the unit horizontal part of the reference field (4.3)."""
    v = proj_perp_apply(_E3, mag_ref_ned)
    return v / norm(v)


@njit(cache=True)
def conditioned_step(q, bias, gyro, accel, mag, v_ref, dt, k1, k2, k3, k4, kb, delta):
    """One observer update; returns ``(q, bias)``.  ``v_ref`` = ``v_I``."""
    a_norm = norm(accel)
    if a_norm > _MIN_NORM:
        u_b = -accel / a_norm
    else:  # free fall: no direction to correct towards
        u_b = rotate_inv(q, _E3)
    u_hat = rotate_inv(q, _E3)
    corr_u = cross(u_b, u_hat)
    sigma_r = k1 * corr_u
    sigma_b = -k3 * corr_u
    pm = proj_perp_apply(u_b, mag)
    pm_norm = norm(pm)
    if pm_norm > _MIN_NORM:  # a field along the vertical gives no heading
        v_b = pm / pm_norm
        v_hat = rotate_inv(q, v_ref)
        corr_v = cross(v_b, v_hat)
        sigma_r = sigma_r + k2 * dot(u_hat, corr_v) * u_hat  # k2 u^ u^T (v x v^)
        sigma_b = sigma_b - k4 * corr_v
    omega = gyro - bias + sigma_r
    q_next = integrate(q, omega, dt)  # exact exponential (4.5)-(4.6)
    b_next = bias + dt * (-kb * bias + kb * sat(bias, delta) + sigma_b)  # (4.7)
    return q_next, b_next


def bias_bound(k3: float, k4: float, kb: float, delta: float) -> float:
    """Property 5: ``|b^| <= Delta + (k3 + k4)/kb`` for all time."""
    return delta + (k3 + k4) / kb

