"""The seam between the world and the firmware: what crosses the APM's pins.

The world's sensor models produce these raw samples (datasheet units: LSB,
microseconds, inches) and the firmware's drivers turn them back into SI.
The datasheet scale factors live here because both sides of the seam must
agree on them, exactly as a driver and the chip it reads agree.

Sensor axes are taken to coincide with the body frame FRD (the APM 2.5's
board rotation is a fixed permutation that its own driver applies; we model
the board as already aligned).
"""
from __future__ import annotations

from typing import NamedTuple

import math
from dataclasses import dataclass, field

import numpy as np

# MPU6000 at FS_SEL=2 (+-1000 deg/s) and AFS_SEL=1 (+-4 g): register map rev 4.2.
GYRO_LSB_PER_RAD_S = 32.8 * 180.0 / math.pi
ACCEL_LSB_PER_G = 8192.0
STANDARD_GRAVITY_M_S2 = 9.80665  # the chip's "g"; the thesis's g = 9.81 is a model constant
ACCEL_LSB_PER_M_S2 = ACCEL_LSB_PER_G / STANDARD_GRAVITY_M_S2
INT16_MIN, INT16_MAX = -32768, 32767

# HMC5883L at gain setting 1 (+-1.3 Ga): 1090 LSB/Ga; an axis out of range
# reads -4096 (datasheet "data output register overflow").
MAG_LSB_PER_GAUSS = 1090.0
MAG_OVERFLOW = -4096
MAG_RANGE_LSB = 2047

# Maxbotix LV-EZ0: analog output reports whole inches, 6 to 254.
SONAR_MIN_IN, SONAR_MAX_IN = 6, 254
INCH_M = 0.0254

RC_CHANNELS = 8


class ImuSample(NamedTuple):
    """One MPU6000 sample (after its internal DLPF), raw int16 counts."""
    t_us: int
    gyro_lsb: tuple[int, int, int]
    accel_lsb: tuple[int, int, int]


class MagSample(NamedTuple):
    t_us: int
    mag_lsb: tuple[int, int, int]


class SonarSample(NamedTuple):
    t_us: int
    range_in: int


class RcFrame(NamedTuple):
    """PPM receiver: channel pulse widths in microseconds (1: roll, 2: pitch,
    3: throttle, 4: yaw, 5: mode switch, as ArduCopter maps them)."""
    t_us: int
    channels_us: tuple[int, ...]


@dataclass
class SensorFrame:
    """Everything new on the pins since the last firmware tick."""
    t_us: int
    imu: list[ImuSample] = field(default_factory=list)
    mag: MagSample | None = None
    sonar: SonarSample | None = None
    rc: RcFrame | None = None


def gyro_to_rad_s(lsb) -> np.ndarray:
    return np.asarray(lsb, dtype=float) / GYRO_LSB_PER_RAD_S


def accel_to_m_s2(lsb) -> np.ndarray:
    return np.asarray(lsb, dtype=float) / ACCEL_LSB_PER_M_S2


def mag_to_gauss(lsb) -> np.ndarray:
    return np.asarray(lsb, dtype=float) / MAG_LSB_PER_GAUSS
