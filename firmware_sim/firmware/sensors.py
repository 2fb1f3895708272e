"""Stage 1, the drivers: a :class:`firmware_sim.hal.SensorFrame` (raw counts) -> :class:`Readings`.

The 100 Hz loop averages the 200 Hz IMU samples it finds (as ArduCopter does)
and removes the gyro offset it averaged at boot while the vehicle sat still;
arming waits for that.  Magnetometer and sonar samples land in their
"registers" whenever the chip has one; the sub-rate task reads a register on
its own ticks (every ``loop/mag`` and ``loop/sonar`` ticks), so the same loop
runs in lockstep and in real time.  RC comes from the receiver or, where set,
from a ground station's RC_CHANNELS_OVERRIDE.

The state is the chips' registers and what the drivers last read, in one
:class:`SensorState` of four parts that change at their own rates.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from flightmath.magnetometer_model import soft_iron_matrix
from flightmath.vehicle import GRAVITY_M_S2
from firmware_sim import hal

from .arming import Health
from .config import FirmwareParams, LoopRates, MagCalibration
from .failsafes import RC_LOSS_TIMEOUT_S, rc_lost
from .records import Readings
from .sticks import Sticks, sticks_from_rc

NEVER = -10**9               # the tick of something that has not happened
IMU_STALE_S = 0.05           # no IMU sample this long: unhealthy (10 samples at 200 Hz)
MAG_STALE_S = 0.1            # no good compass sample this long: unhealthy (5 at 50 Hz)
RC_RELEASE, RC_KEEP = 0, 65535   # RC_CHANNELS_OVERRIDE: back to the receiver; leave as it was
THROTTLE, MODE_SWITCH = 2, 4  # channel indices (3 and 5, as ArduCopter maps them)


@dataclass(frozen=True, slots=True)
class MagCorrection:
    """(3.2): ``m = K^-1 (m~ - b)`` from the stored calibration (3.1)."""
    k_inv: np.ndarray
    offset_gauss: np.ndarray

    @classmethod
    def of(cls, cal: MagCalibration) -> MagCorrection:
        return cls(np.linalg.inv(soft_iron_matrix(cal.scale, cal.misalignment_rad)),
                   np.asarray(cal.offset_gauss))


class ImuState(NamedTuple):
    cal_ticks: int                 # boot calibration length
    cal_n: int                     # samples averaged so far
    cal_sum: np.ndarray
    offset_rad_s: np.ndarray       # the boot gyro offset
    gyro_rad_s: np.ndarray
    accel_m_s2: np.ndarray
    saturated: bool
    last_tick: int

    @classmethod
    def boot(cls, cal_ticks: int) -> ImuState:
        return cls(cal_ticks, 0, np.zeros(3), np.zeros(3), np.zeros(3),
                   np.array([0.0, 0.0, -GRAVITY_M_S2]), False, NEVER)

    @property
    def calibrated(self) -> bool:
        return self.cal_n >= self.cal_ticks


class MagState(NamedTuple):
    register: hal.MagSample | None
    gauss: np.ndarray              # the last good sample, calibrated
    overflow: bool
    last_tick: int                 # of the last good sample
    reads: int

    @classmethod
    def boot(cls) -> MagState:
        return cls(None, np.zeros(3), False, NEVER, 0)


class SonarState(NamedTuple):
    register: hal.SonarSample | None = None
    last_tick: int = NEVER
    reads: int = 0


class RcState(NamedTuple):
    receiver_us: tuple[int, ...] = ()    # the last receiver frame
    last_rx_tick: int = NEVER
    override_us: tuple[int, ...] = (RC_RELEASE,) * hal.RC_CHANNELS
    override_tick: int = NEVER
    effective_us: tuple[int, ...] = ()   # what the firmware uses (for RC_CHANNELS)
    sticks: Sticks = Sticks()
    mode_switch_us: int | None = None


class SensorState(NamedTuple):
    imu: ImuState
    mag: MagState
    sonar: SonarState
    rc: RcState

    @classmethod
    def boot(cls, params: FirmwareParams) -> SensorState:
        return cls(ImuState.boot(int(round(params.gyro_cal_s * params.loop_rate_hz))), MagState.boot(),
                   SonarState(), RcState())


def read_imu(samples, tick: int, st: ImuState) -> ImuState:
    if not samples:
        return st
    gx = gy = gz = ax = ay = az = 0
    saturated = False
    for s in samples:
        g, a = s.gyro_lsb, s.accel_lsb
        gx, gy, gz, ax, ay, az = gx + g[0], gy + g[1], gz + g[2], ax + a[0], ay + a[1], az + a[2]
        # A reading pinned at an int16 limit is a saturated axis.
        saturated = (saturated or hal.INT16_MAX in g or hal.INT16_MIN in g
                     or hal.INT16_MAX in a or hal.INT16_MIN in a)
    n = len(samples)
    gyro = hal.gyro_to_rad_s((gx / n, gy / n, gz / n))
    cal_n, cal_sum, offset = st.cal_n, st.cal_sum, st.offset_rad_s
    if cal_n < st.cal_ticks:
        cal_sum = cal_sum + gyro
        cal_n += 1
        offset = cal_sum / cal_n
    return ImuState(st.cal_ticks, cal_n, cal_sum, offset, gyro - offset,
                    hal.accel_to_m_s2((ax / n, ay / n, az / n)), saturated, tick)


def read_mag(sample, tick: int, due: bool, st: MagState, cal: MagCorrection) -> MagState:
    register = st.register if sample is None else sample
    if not (due and register is not None):
        return st if register is st.register else MagState(register, st.gauss, st.overflow,
                                                            st.last_tick, st.reads)
    if hal.MAG_OVERFLOW in register.mag_lsb:
        return MagState(None, st.gauss, True, st.last_tick, st.reads)
    gauss = cal.k_inv @ (hal.mag_to_gauss(register.mag_lsb) - cal.offset_gauss)  # (3.2)
    return MagState(None, gauss, False, tick, st.reads + 1)


def read_rc(frame_rc, tick: int, st: RcState, params: FirmwareParams, dt: float) -> RcState:
    receiver, last_rx = st.receiver_us, st.last_rx_tick
    if frame_rc is not None:
        receiver, last_rx = frame_rc.channels_us, tick
    effective, sticks, mode_us = st.effective_us, st.sticks, st.mode_switch_us
    override_live = (tick - st.override_tick) * dt <= params.failsafe.rc_override_timeout_s
    if frame_rc is not None or override_live or st.override_tick == tick - 1:  # or just expired
        ch = list(receiver) or [0] * hal.RC_CHANNELS
        if override_live:
            ch = [o if o else c for o, c in zip(st.override_us, ch + [0] * (hal.RC_CHANNELS - len(ch)))]
        effective = tuple(ch)
        if ch[THROTTLE]:
            sticks = sticks_from_rc(ch[:4], params.rc)
        mode_us = ch[MODE_SWITCH] if len(ch) > MODE_SWITCH and ch[MODE_SWITCH] else None
    if not override_live and rc_lost(tick, last_rx, dt):
        sticks = Sticks()  # no transmitter and no override: hands off
    if (receiver is st.receiver_us and effective is st.effective_us and sticks is st.sticks
            and mode_us == st.mode_switch_us):
        return st
    return RcState(receiver, last_rx, st.override_us, st.override_tick, effective, sticks, mode_us)


def rc_override(st: RcState, channels_us, tick: int) -> RcState:
    """RC_CHANNELS_OVERRIDE: 0 releases a channel to the receiver,
    65535 leaves it as it was (MAVLink's convention)."""
    override = list(st.override_us)
    for i, v in enumerate(list(channels_us)[:hal.RC_CHANNELS]):
        if v != RC_KEEP:
            override[i] = int(v)
    return st._replace(override_us=tuple(override), override_tick=tick)


def health(st: SensorState, tick: int, params: FirmwareParams) -> Health:
    """Each input fresh (its last sample recent enough) and sane."""
    hz, imu, mag = params.loop_rate_hz, st.imu, st.mag
    return Health(tick - imu.last_tick <= IMU_STALE_S * hz and not imu.saturated,
                  tick - mag.last_tick <= MAG_STALE_S * hz and not mag.overflow,
                  tick - st.sonar.last_tick <= params.altitude.sonar_timeout_s * hz,
                  tick - st.rc.last_rx_tick <= RC_LOSS_TIMEOUT_S * hz)


def read_sensors(frame: hal.SensorFrame, tick: int, st: SensorState, params: FirmwareParams,
                 rates: LoopRates, cal: MagCorrection) -> tuple[Readings, SensorState]:
    imu = read_imu(frame.imu, tick, st.imu)
    rc = read_rc(frame.rc, tick, st.rc, params, rates.dt)
    mag = read_mag(frame.mag, tick, tick % rates.mag_every == 0, st.mag, cal)
    sonar, sonar_m, sonar_dt = st.sonar, None, 0.0
    register = sonar.register if frame.sonar is None else frame.sonar
    if tick % rates.sonar_every == 0 and register is not None:
        sonar_m = register.range_in * hal.INCH_M
        sonar_dt = (tick - sonar.last_tick) * rates.dt
        sonar = SonarState(None, tick, sonar.reads + 1)
    elif register is not sonar.register:
        sonar = SonarState(register, sonar.last_tick, sonar.reads)
    new = SensorState(imu, mag, sonar, rc)
    return Readings(tick, imu.gyro_rad_s, imu.accel_m_s2, mag.gauss, mag.last_tick == tick,
                    sonar_m, sonar_dt, rc.sticks, rc.mode_switch_us, health(new, tick, params)), new
