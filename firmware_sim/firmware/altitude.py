"""Sonar altitude hold, derived in NED (replaces the thesis's 4.20-4.26).

Height above the surface below is ``h = -z + z_G`` (z down, z_G the surface's
NED z).  With thrust along ``-body z``, ``m v_z' = m g - T R33`` (2.21) where
``R33 = cos(roll) cos(pitch)``, so for a level-moving surface

    h'' = -v_z' = T R33 / m - g.

Asking for ``h'' = a_cmd`` therefore needs ``T = m (g + a_cmd) / R33``; the
PID ``a_cmd = kp (h_d - h) + kd (h_d' - h') + ki int(h_d - h)`` places the
closed-loop poles.  (The thesis's 4.22 has the sign of T flipped.)

The height and climb rate come from a third-order complementary filter that
fuses the 20 Hz sonar with the 100 Hz vertical acceleration from the IMU,
``a_up = -(R a_B + g e3)_z``, and estimates the accelerometer's vertical bias.
Its gains follow from one time constant (``k1 = 3/tc, k2 = 3/tc^2,
k3 = 1/tc^3``: a triple pole at ``-1/tc``).
"""
from __future__ import annotations

from typing import NamedTuple

from dataclasses import dataclass

import numpy as np

from flightmath.params import spec
from flightmath.vehicle import GRAVITY_M_S2


@dataclass(frozen=True)
class AltitudeParams:
    kp_1_s2: float = spec(4.0, ge=0.0, le=100.0, unit="1/s^2")
    kd_1_s: float = spec(4.0, ge=0.0, le=100.0, unit="1/s")
    ki_1_s3: float = spec(1.0, ge=0.0, le=100.0, unit="1/s^3")
    integral_limit_m_s2: float = spec(2.0, ge=0.0, le=20.0, unit="m/s^2",
                                      doc="anti-windup: |ki int e| never exceeds this")
    accel_limit_m_s2: float = spec(4.0, gt=0.0, le=20.0, unit="m/s^2")
    filter_time_constant_s: float = spec(0.5, gt=0.01, le=10.0, unit="s")
    max_climb_rate_m_s: float = spec(1.0, gt=0.0, le=10.0, unit="m/s",
                                     doc="throttle stick full up in ALT_HOLD")
    stick_deadband: float = spec(0.1, ge=0.0, lt=0.5, doc="of the throttle range, about centre")
    sonar_timeout_s: float = spec(0.3, gt=0.0, le=5.0, unit="s")


class HeightEstimate(NamedTuple):
    height_m: float = 0.0
    climb_rate_m_s: float = 0.0
    accel_bias_m_s2: float = 0.0
    initialised: bool = False


def vertical_accel_up(q_rot: np.ndarray, accel_body_m_s2) -> float:
    """Upward inertial acceleration from specific force: ``-(R a_B + g e3)_z``."""
    a_ned_z = q_rot[2] @ np.asarray(accel_body_m_s2, dtype=float) + GRAVITY_M_S2
    return -float(a_ned_z)


def predict_height(est: HeightEstimate, accel_up_m_s2: float, dt: float) -> HeightEstimate:
    if not est.initialised:
        return est
    a = accel_up_m_s2 - est.accel_bias_m_s2
    return HeightEstimate(est.height_m + dt * est.climb_rate_m_s + 0.5 * dt * dt * a,
                          est.climb_rate_m_s + dt * a, est.accel_bias_m_s2, True)


def correct_height(est: HeightEstimate, measured_height_m: float, dt: float,
                   params: AltitudeParams) -> HeightEstimate:
    """Complementary correction with the error ``e = h_sonar - h^`` over ``dt``."""
    if not est.initialised:
        return HeightEstimate(measured_height_m, 0.0, 0.0, True)
    tc = params.filter_time_constant_s
    e = measured_height_m - est.height_m
    return HeightEstimate(est.height_m + dt * (3.0 / tc) * e,
                          est.climb_rate_m_s + dt * (3.0 / tc ** 2) * e,
                          est.accel_bias_m_s2 - dt * (1.0 / tc ** 3) * e, True)


class AltitudeHoldState(NamedTuple):
    integral_m_s2: float = 0.0


def altitude_thrust(state: AltitudeHoldState, est: HeightEstimate, target_height_m: float,
                    target_climb_m_s: float, r33: float, mass_kg: float, dt: float,
                    params: AltitudeParams) -> tuple[float, AltitudeHoldState]:
    """Collective thrust (N) that makes ``h'' = a_cmd``; returns the new state."""
    err = target_height_m - est.height_m
    lim = params.integral_limit_m_s2
    integral = min(max(state.integral_m_s2 + params.ki_1_s3 * err * dt, -lim), lim)
    a_cmd = (params.kp_1_s2 * err + params.kd_1_s * (target_climb_m_s - est.climb_rate_m_s)
             + integral)
    a_lim = params.accel_limit_m_s2
    a_cmd = min(max(a_cmd, -a_lim), a_lim)
    tilt_factor = max(r33, 0.5)  # never divide by a near-horizontal attitude
    return mass_kg * (GRAVITY_M_S2 + a_cmd) / tilt_factor, AltitudeHoldState(integral)
