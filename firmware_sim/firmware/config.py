"""Every firmware setting in one schema (configs/firmware.toml).

These are the values the APM would keep in EEPROM; issue 3 exposes them over
the MAVLink parameter protocol.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from flightmath.magnetometer_model import CALIBRATION_LIMITS, THUNDER_BAY_FIELD_NED_GAUSS
from flightmath.params import ConfigError, spec

from .altitude import AltitudeParams
from .arming import ArmingParams
from .attitude import AttitudeGains
from .observer import ObserverParams
from .safety import SafetyParams
from .sticks import RcCalibration, StabilizeParams

MIN_HORIZONTAL_FIELD_G = 1e-3   # a reference field flatter than this gives no heading

# ArduCopter flight-mode numbers, so stock tools show the right names.
MODE_STABILIZE, MODE_ALT_HOLD, MODE_LAND, MODE_GUIDED_NOGPS = 0, 2, 9, 20
MODE_NAMES = {MODE_STABILIZE: "STABILIZE", MODE_ALT_HOLD: "ALT_HOLD", MODE_LAND: "LAND",
              MODE_GUIDED_NOGPS: "GUIDED_NOGPS"}


@dataclass(frozen=True)
class MagCalibration:
    """(3.1): ``m~ = K_m(E, rho) m + xi``; the firmware applies (3.2).  Table 3.3."""
    # The limits are flightmath's, shared with the ground station's fit check and MAGCAL_*.
    scale: tuple[float, ...] = spec((0.7755, 0.7583, 0.6833), length=3,
                                    **CALIBRATION_LIMITS["scale"])
    misalignment_rad: tuple[float, ...] = spec((-0.0421, 0.0078, -0.0464), length=3, unit="rad",
                                               **CALIBRATION_LIMITS["misalignment_rad"])
    offset_gauss: tuple[float, ...] = spec((0.0952, 0.0045, 0.0854), length=3, unit="G",
                                           **CALIBRATION_LIMITS["offset_gauss"])


@dataclass(frozen=True)
class LandParams:
    descent_rate_m_s: float = spec(0.5, gt=0.0, le=3.0, unit="m/s")
    final_descent_rate_m_s: float = spec(0.25, gt=0.0, le=3.0, unit="m/s",
                                         doc="below final_height_m")
    final_height_m: float = spec(0.6, gt=0.0, le=10.0, unit="m")
    touchdown_height_m: float = spec(0.2, gt=0.0, le=2.0, unit="m",
                                     doc="sonar height at which the gear is on the deck")
    touchdown_hold_s: float = spec(1.0, gt=0.0, le=10.0, unit="s")


@dataclass(frozen=True)
class FailsafeParams:
    setpoint_timeout_s: float = spec(0.2, gt=0.0, le=5.0, unit="s",
                                     doc="GUIDED_NOGPS setpoint older than this: level, ALT_HOLD")
    gcs_timeout_s: float = spec(5.0, gt=0.0, le=60.0, unit="s",
                                doc="no ground-station heartbeat this long while armed: LAND")
    rc_override_timeout_s: float = spec(1.0, gt=0.0, le=10.0, unit="s",
                                        doc="RC_CHANNELS_OVERRIDE expires without a refresh")


@dataclass(frozen=True)
class FirmwareParams:
    loop_rate_hz: int = spec(100, ge=50, le=1000, unit="Hz", doc="thesis 3.1.2")
    mag_rate_hz: int = spec(50, ge=1, le=100, unit="Hz")
    sonar_rate_hz: int = spec(20, ge=1, le=100, unit="Hz")
    mag_ref_ned_gauss: tuple[float, ...] = spec(THUNDER_BAY_FIELD_NED_GAUSS, length=3,
                                                ge=-2.0, le=2.0, unit="G",
                                                doc="Thunder Bay (thesis 3.2.2)")
    gyro_cal_s: float = spec(1.0, ge=0.0, le=10.0, unit="s",
                             doc="gyro offsets averaged at boot while still; arming waits")
    flight_modes: tuple[int, ...] = spec((0, 0, 2, 2, 9, 9), length=6, ge=0, le=27,
                                         doc="RC channel 5 bands, ArduCopter FLTMODE1..6")
    observer: ObserverParams = ObserverParams()
    attitude: AttitudeGains = AttitudeGains()
    altitude: AltitudeParams = AltitudeParams()
    stabilize: StabilizeParams = StabilizeParams()
    rc: RcCalibration = RcCalibration()
    arming: ArmingParams = ArmingParams()
    land: LandParams = LandParams()
    mag_calibration: MagCalibration = MagCalibration()
    failsafe: FailsafeParams = FailsafeParams()
    safety: SafetyParams = SafetyParams()

    def __post_init__(self):
        # Rules across tables: a set where each value is in range can still be
        # one no vehicle should fly (checked for a PARAM_SET and an EEPROM alike).
        angle_max = self.safety.angle_max_deg
        for key, tilt in (("stabilize.max_tilt_deg", self.stabilize.max_tilt_deg),
                          ("arming.max_tilt_deg", self.arming.max_tilt_deg)):
            if tilt > angle_max:
                raise ConfigError("", key, f"{tilt} exceeds safety.angle_max_deg ({angle_max})")
        # The observer is integrated once a tick (explicit Euler): a rate gain k
        # with k dt >= 1 overshoots every tick and diverges (k1 = 35, kb = 258 at
        # 100 Hz sent the bias to 1e38 in the fuzz test).
        dt = 1.0 / self.loop_rate_hz
        c, s = self.observer.conditioned, self.observer.standard
        for key, k in (("observer.conditioned.k1", c.k1), ("observer.conditioned.k2", c.k2),
                       ("observer.conditioned.kb", c.kb), ("observer.standard.k1", s.k1),
                       ("observer.standard.k2", s.k2), ("observer.standard.ki", s.ki)):
            if k * dt >= 1.0:
                raise ConfigError("", key, f"{k:g} is unstable at loop_rate_hz {self.loop_rate_hz}: "
                                  f"expected < {self.loop_rate_hz}")
        # The observer takes its heading from the field's horizontal part (and
        # refuses a field without one): a set that leaves none cannot fly.
        if math.hypot(self.mag_ref_ned_gauss[0], self.mag_ref_ned_gauss[1]) < MIN_HORIZONTAL_FIELD_G:
            raise ConfigError("", "mag_ref_ned_gauss", f"horizontal part below {MIN_HORIZONTAL_FIELD_G} G: "
                              "no heading reference")
        if self.land.touchdown_height_m >= self.land.final_height_m:
            raise ConfigError("", "land.touchdown_height_m", f"{self.land.touchdown_height_m} is not "
                              f"below land.final_height_m ({self.land.final_height_m})")
        for name in ("mag_rate_hz", "sonar_rate_hz"):
            rate = getattr(self, name)
            if self.loop_rate_hz % rate:
                raise ConfigError("", name, f"must divide loop_rate_hz ({self.loop_rate_hz}) "
                                  "so the sub-rate is a whole number of ticks")
        for i, mode in enumerate(self.flight_modes):
            if mode not in MODE_NAMES:
                raise ConfigError("", f"flight_modes[{i}]", "expected 0 (STABILIZE), 2 (ALT_HOLD), "
                                  "9 (LAND) or 20 (GUIDED_NOGPS)")


@dataclass(frozen=True)
class LoopRates:
    """The tick and its sub-rates, in ticks: fixed at boot (``update_params`` refuses a change)."""
    hz: int
    dt: float
    mag_every: int
    sonar_every: int

    @classmethod
    def of(cls, params: FirmwareParams) -> "LoopRates":
        return cls(params.loop_rate_hz, 1.0 / params.loop_rate_hz,
                   params.loop_rate_hz // params.mag_rate_hz, params.loop_rate_hz // params.sonar_rate_hz)
