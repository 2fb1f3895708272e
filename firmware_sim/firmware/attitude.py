"""Quaternion attitude law (thesis 4.8-4.10; Tayebi and McGilvray [33, 34]).

    tau = -Gamma (Omega_y - b^) - alpha q~,   q~ = vec(Q_d^-1 (x) Q^)      (4.10)

``q~`` is taken in the hemisphere ``q~0 >= 0``
(:func:`flightmath.quaternion.error_vector`): the law then always turns the
short way, and a sign flip of ``Q^`` (the same attitude) gives the same torque,
so the vehicle never unwinds a full turn.  The law needs no model parameters.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flightmath.params import spec
from flightmath.quaternion import error_vector


@dataclass(frozen=True)
class AttitudeGains:
    """Flight values (4.11); thesis simulation 1 used Gamma = 0.4 I, alpha = 2.3."""
    gamma_n_m_s: tuple[float, ...] = spec((0.8, 0.8, 0.1), length=3, ge=0.0, le=50.0,
                                          unit="N m s/rad")
    alpha_n_m: float = spec(4.2, gt=0.0, le=100.0, unit="N m")


def attitude_torque(q_desired, q_estimate, gyro_rad_s, bias_rad_s, gains: AttitudeGains) -> np.ndarray:
    """Body torque demand (N m) of (4.10)."""
    q_err = error_vector(np.asarray(q_desired, dtype=float), np.asarray(q_estimate, dtype=float))
    g, b, gamma, alpha = gyro_rad_s, bias_rad_s, gains.gamma_n_m_s, gains.alpha_n_m
    return np.array([-gamma[i] * (g[i] - b[i]) - alpha * q_err[i] for i in range(3)])
