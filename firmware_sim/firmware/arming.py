"""Arming: the pre-arm checks (each failure carries the reason a pilot would be told)
and the stick gesture.  ``Firmware.arm`` applies them."""
from __future__ import annotations

from typing import NamedTuple

import math
from dataclasses import dataclass

from flightmath.params import spec
from flightmath.quaternion import to_euler


@dataclass(frozen=True)
class ArmingParams:
    max_tilt_deg: float = spec(10.0, gt=0.0, le=60.0, unit="deg")
    max_throttle: float = spec(0.05, ge=0.0, le=0.5, doc="throttle must be below this")
    stick_hold_s: float = spec(1.0, ge=0.0, le=10.0, unit="s",
                               doc="throttle low + yaw full right (left) this long arms (disarms)")


class Health(NamedTuple):
    """What the firmware knows about its inputs at this tick."""
    imu_ok: bool
    mag_ok: bool
    sonar_ok: bool
    rc_ok: bool


def arming_failures(throttle: float, roll_rad: float, pitch_rad: float, health: Health,
                    params: ArmingParams, throttle_required: bool = True) -> list[str]:
    """Empty when arming is allowed; otherwise the reasons, most important first."""
    reasons = []
    if not health.imu_ok:
        reasons.append("IMU unhealthy: no samples or saturated")
    if not health.mag_ok:
        reasons.append("compass unhealthy: no recent sample or overflow")
    if not health.sonar_ok:
        reasons.append("sonar unhealthy: no recent reading")
    if throttle_required and not health.rc_ok:
        reasons.append("RC not present")
    if throttle_required and health.rc_ok and throttle > params.max_throttle:
        reasons.append(f"throttle not low ({throttle:.2f} > {params.max_throttle:.2f})")
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(roll_rad) * math.cos(pitch_rad)))))
    if tilt > params.max_tilt_deg:
        reasons.append(f"not level (tilt {tilt:.1f} deg > {params.max_tilt_deg:.1f} deg)")
    return reasons


GYRO_CAL_REASON = "gyro calibration in progress: keep the vehicle still"
STICK_FULL = 0.9          # yaw stick beyond this (of full deflection) is "full" for the gesture
ARM, DISARM = "arm", "disarm"


class ArmingState(NamedTuple):
    armed: bool = False
    stick_hold_s: float = 0.0     # how long the arm/disarm gesture has been held


def stick_gesture(throttle: float, yaw: float, st: ArmingState, dt: float,
                  params: ArmingParams) -> tuple[str | None, ArmingState]:
    """ArduCopter's stick arming: throttle low and yaw full right (left) for
    ``stick_hold_s`` arms (disarms); one action per hold.  Returns ARM, DISARM or None."""
    if throttle <= params.max_throttle and abs(yaw) > STICK_FULL:
        held = st.stick_hold_s + dt
    else:
        held = 0.0
    action = None
    if held >= params.stick_hold_s:
        held = -1e9  # one action per hold
        if yaw > 0 and not st.armed:
            action = ARM
        elif yaw < 0 and st.armed:
            action = DISARM
    return action, (st if held == st.stick_hold_s else ArmingState(st.armed, held))


def preflight_failures(gyro_calibrated: bool, throttle: float, q, health: Health,
                       params: ArmingParams, throttle_required: bool) -> list[str]:
    """The arming checks: gyro calibration first, then :func:`arming_failures`."""
    if not gyro_calibrated:
        return [GYRO_CAL_REASON]
    roll, pitch, _ = to_euler(q)
    return arming_failures(throttle, roll, pitch, health, params, throttle_required=throttle_required)
