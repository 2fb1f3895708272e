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
    """Gamma (roll, pitch, yaw) and alpha of (4.10).

    The defaults are not the thesis's flight values (4.11), :data:`THESIS_FLIGHT_GAINS`:
    those were tuned on the real vehicle, whose inertia the thesis does not give, and on
    the assumed J = 0.0135 kg m^2 the roll/pitch rate loop (crossover near Gamma/J, behind
    the rotors' lag, the gyro's DLPF and the 100 Hz hold) has a gain margin of only
    1.2-1.3: a 20 % lighter airframe limit-cycles between the motor limits.  Alpha keeps
    the flight value; Gamma = 0.3 gives 2.5 at the nominal vehicle and >= 1.5 over the
    robustness sweep's vehicles (tests/firmware/test_attitude_margin.py).  Yaw keeps its
    flight value (J_z = 0.024: slow, far from the limit).  The measurements and the sweep
    comparison: docs/architecture.md, "The attitude loop's margin"."""
    gamma_n_m_s: tuple[float, ...] = spec((0.3, 0.3, 0.1), length=3, ge=0.0, le=50.0,
                                          unit="N m s/rad")
    alpha_n_m: float = spec(4.2, gt=0.0, le=100.0, unit="N m")


THESIS_FLIGHT_GAINS = AttitudeGains(gamma_n_m_s=(0.8, 0.8, 0.1), alpha_n_m=4.2)    # (4.11)


def attitude_torque(q_desired, q_estimate, gyro_rad_s, bias_rad_s, gains: AttitudeGains) -> np.ndarray:
    """Body torque demand (N m) of (4.10)."""
    q_err = error_vector(np.asarray(q_desired, dtype=float), np.asarray(q_estimate, dtype=float))
    g, b, gamma, alpha = gyro_rad_s, bias_rad_s, gains.gamma_n_m_s, gains.alpha_n_m
    return np.array([-gamma[i] * (g[i] - b[i]) - alpha * q_err[i] for i in range(3)])
