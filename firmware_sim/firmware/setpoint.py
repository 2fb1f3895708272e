"""Stage 3: sticks or ground-station setpoint + :class:`Estimate` -> :class:`Setpoint`.

Per mode (``modes.py`` decides which):

* GUIDED_NOGPS: the ground station's attitude and thrust, within the guided
  lean and thrust limits (``safety.py``); the heading target follows the vehicle.
* STABILIZE: sticks to attitude (thesis 3.2.1), throttle to thrust (4.15).
* ALT_HOLD: sticks to attitude; the throttle stick commands a climb rate
  about its centre and the altitude hold (``altitude.py``) makes the thrust.
* LAND: the same hold with a fixed descent profile.

Whatever the source, the tilt is then cut to ANGLE_MAX.  The stage owns the
heading and height targets, the altitude-hold integrator and the last
ground-station setpoint (:class:`SetpointState`); ``modes.set_mode`` resets
them on a mode change, ``Firmware.arm`` at arming.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from flightmath.quaternion import to_euler
from flightmath.vehicle import Vehicle

from .altitude import AltitudeHoldState, altitude_thrust
from .config import MODE_ALT_HOLD, MODE_GUIDED_NOGPS, MODE_STABILIZE, FirmwareParams
from .records import Estimate, Setpoint
from .safety import limit_tilt
from .sticks import Sticks, stabilize_setpoint, throttle_thrust

NEVER = -10**9
TARGET_LEASH_M = 0.5        # the height target never runs further than this from the vehicle
HANDS_OFF = Sticks(throttle=0.5)   # level, hold the sonar height


class SetpointState(NamedTuple):
    yaw_target_rad: float
    height_target_m: float
    alt_hold: AltitudeHoldState
    guided_q: np.ndarray              # the last ground-station setpoint
    guided_thrust_n: float
    guided_tick: int                  # when it arrived

    @classmethod
    def boot(cls) -> SetpointState:
        return cls(0.0, 0.0, AltitudeHoldState(), np.array([1.0, 0.0, 0.0, 0.0]), 0.0, NEVER)


def heading_rad(est_q) -> float:
    return float(to_euler(est_q)[2])


def setpoint(est: Estimate, sticks: Sticks, mode: int, hands_off: bool, armed: bool,
             st: SetpointState, params: FirmwareParams, vehicle: Vehicle,
             dt: float) -> tuple[Setpoint, SetpointState]:
    q_d, thrust, st = _mode_setpoint(est, HANDS_OFF if hands_off else sticks, mode, armed, st,
                                     params, vehicle, dt)
    # ANGLE_MAX on every source: sticks, setpoints, failsafes.
    return Setpoint(limit_tilt(q_d, math.radians(params.safety.angle_max_deg)), thrust), st


def _mode_setpoint(est, s, mode, armed, st, p, vehicle, dt):
    if mode == MODE_GUIDED_NOGPS:
        sp = p.safety
        t_max = vehicle.max_collective_thrust_n
        thrust = min(max(st.guided_thrust_n, sp.guided_thrust_min * t_max), sp.guided_thrust_max * t_max)
        q_d = limit_tilt(st.guided_q, math.radians(sp.guided_tilt_max_deg))
        return q_d, thrust, _with(st, yaw=heading_rad(est.q))
    yaw = st.yaw_target_rad
    if not armed or s.throttle <= p.arming.max_throttle:
        # On the ground the yaw stick arms and disarms; it must not wind
        # up a heading the vehicle would snap to at take-off.
        yaw = heading_rad(est.q)
    q_d, yaw = stabilize_setpoint(s, yaw, dt, p.stabilize)
    if mode == MODE_STABILIZE:
        return q_d, throttle_thrust(s.throttle, vehicle.max_collective_thrust_n), _with(st, yaw=yaw)
    alt = p.altitude
    if mode == MODE_ALT_HOLD:
        stick = s.throttle - 0.5
        band = alt.stick_deadband
        climb = 0.0 if abs(stick) <= band else \
            math.copysign((abs(stick) - band) / (0.5 - band), stick) * alt.max_climb_rate_m_s
    else:  # LAND: level-ish (pilot may still nudge) and a fixed descent profile
        lp = p.land
        rate = lp.descent_rate_m_s if est.height.height_m > lp.final_height_m \
            else lp.final_descent_rate_m_s
        climb = -rate
    # Move the target with the commanded climb, but never let it run away
    # from the vehicle (on the ground it would wind the loop up).
    h = est.height.height_m
    target = min(max(st.height_target_m + climb * dt, h - TARGET_LEASH_M), h + TARGET_LEASH_M)
    thrust, hold = altitude_thrust(st.alt_hold, est.height, target, climb, est.r33,
                                   vehicle.mass_kg, dt, alt)
    return q_d, thrust, SetpointState(yaw, target, hold, st.guided_q, st.guided_thrust_n,
                                      st.guided_tick)


def _with(st: SetpointState, yaw: float) -> SetpointState:
    return SetpointState(yaw, st.height_target_m, st.alt_hold, st.guided_q, st.guided_thrust_n,
                         st.guided_tick)


def take_off_targets(st: SetpointState, q, height_m: float) -> SetpointState:
    """At arming: hold the present heading and height, the integrator from zero."""
    return SetpointState(heading_rad(q), height_m, AltitudeHoldState(), st.guided_q, st.guided_thrust_n,
                         st.guided_tick)


def guided_setpoint(st: SetpointState, q, thrust_normalised: float, max_thrust_n: float,
                    tick: int) -> SetpointState:
    """A GUIDED_NOGPS setpoint: attitude and collective thrust as a fraction
    of ``4 b w_max^2``.  The endpoint has validated both."""
    return SetpointState(st.yaw_target_rad, st.height_target_m, st.alt_hold,
                         np.asarray(q, dtype=float) / np.linalg.norm(q),
                         float(thrust_normalised) * max_thrust_n, tick)
