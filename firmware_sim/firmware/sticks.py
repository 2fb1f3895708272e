"""RC pulse widths to normalised sticks, and sticks to an attitude setpoint.

Stick calibration (thesis 3.2.1): each channel has its own min, centre and
max in microseconds.  Roll, pitch and yaw map to ``[-1, 1]`` through the
centre with a small dead band; throttle maps to ``[0, 1]``.

Stabilize (thesis 3.2.1): full roll or pitch stick is +-20 deg; the yaw stick
commands a yaw rate; throttle sets rotor speed linearly, as the ESC would map
the stick's PPM (4.15), so the collective thrust is ``T_max throttle^2``.
Pitch stick forward (PPM above centre, as on Mode-2 transmitters with
ArduCopter's default) gives nose-down pitch.
"""
from __future__ import annotations

from typing import NamedTuple

import math
from dataclasses import dataclass

import numpy as np

from flightmath.params import spec
from flightmath.quaternion import from_euler


@dataclass(frozen=True)
class RcCalibration:
    min_us: tuple[int, ...] = spec((1100, 1100, 1100, 1100), length=4, ge=800, le=2200, unit="us",
                                   doc="roll, pitch, throttle, yaw")
    centre_us: tuple[int, ...] = spec((1500, 1500, 1500, 1500), length=4, ge=800, le=2200, unit="us")
    max_us: tuple[int, ...] = spec((1900, 1900, 1900, 1900), length=4, ge=800, le=2200, unit="us")
    deadband: float = spec(0.03, ge=0.0, lt=0.5, doc="of half the stick range")

    def __post_init__(self):
        from flightmath.params import ConfigError
        for i in range(4):
            if not self.min_us[i] < self.centre_us[i] < self.max_us[i]:
                raise ConfigError("", f"centre_us[{i}]", "expected min_us < centre_us < max_us")


@dataclass(frozen=True)
class StabilizeParams:
    max_tilt_deg: float = spec(20.0, gt=0.0, le=45.0, unit="deg", doc="thesis 3.2.1")
    max_yaw_rate_deg_s: float = spec(90.0, gt=0.0, le=360.0, unit="deg/s")


class Sticks(NamedTuple):
    roll: float = 0.0      # [-1, 1], right positive
    pitch: float = 0.0     # [-1, 1], nose up positive
    throttle: float = 0.0  # [0, 1]
    yaw: float = 0.0       # [-1, 1], clockwise (nose right) positive


def _centred(us: int, lo: int, mid: int, hi: int, deadband: float) -> float:
    x = (us - mid) / (hi - mid) if us >= mid else (us - mid) / (mid - lo)
    x = min(1.0, max(-1.0, x))
    if abs(x) <= deadband:
        return 0.0
    return math.copysign((abs(x) - deadband) / (1.0 - deadband), x)


def sticks_from_rc(channels_us, cal: RcCalibration) -> Sticks:
    ch = channels_us
    roll = _centred(ch[0], cal.min_us[0], cal.centre_us[0], cal.max_us[0], cal.deadband)
    pitch = -_centred(ch[1], cal.min_us[1], cal.centre_us[1], cal.max_us[1], cal.deadband)
    thr = (ch[2] - cal.min_us[2]) / (cal.max_us[2] - cal.min_us[2])
    yaw = _centred(ch[3], cal.min_us[3], cal.centre_us[3], cal.max_us[3], cal.deadband)
    return Sticks(roll, pitch, min(1.0, max(0.0, thr)), yaw)


def stabilize_setpoint(sticks: Sticks, yaw_target_rad: float, dt: float,
                       params: StabilizeParams) -> tuple[np.ndarray, float]:
    """Desired attitude from the sticks; returns ``(q_desired, new_yaw_target)``."""
    tilt = math.radians(params.max_tilt_deg)
    yaw = yaw_target_rad + sticks.yaw * math.radians(params.max_yaw_rate_deg_s) * dt
    yaw = math.atan2(math.sin(yaw), math.cos(yaw))
    return from_euler(sticks.roll * tilt, sticks.pitch * tilt, yaw), yaw


def throttle_thrust(throttle: float, max_collective_thrust_n: float) -> float:
    """Stick linear in rotor speed (4.15), so thrust grows with its square."""
    return max_collective_thrust_n * throttle * throttle
