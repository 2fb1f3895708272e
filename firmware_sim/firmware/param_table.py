"""The firmware's parameters as the MAVLink parameter protocol sees them.

Every gain and setting of :class:`FirmwareParams` has an ArduPilot-style name
(at most 16 characters) and a place in the schema.  A value set over the link
is checked against the schema's own bounds and cross-field rules (by building
the new frozen ``FirmwareParams``), so the TOML loader and the link can never
disagree about what is valid.  Values that only take effect at boot (loop and
sensor rates) are listed read-only.

:class:`ParamStore` also keeps the values the way the APM's EEPROM would:
a small TOML-like ``name = value`` file, rewritten atomically on each change
and applied over the configuration at the next start.
"""
from __future__ import annotations

import dataclasses
import math
import os
import tempfile
import typing
from dataclasses import dataclass
from pathlib import Path

from flightmath.params import ConfigError, from_dict, to_dict

from .config import FirmwareParams

_KINDS = ("conditioned", "standard")

# name -> (path in FirmwareParams, index into a tuple or None)
TABLE: dict[str, tuple[str, int | None]] = {}


def _add(name: str, path: str, index: int | None = None) -> None:
    assert len(name) <= 16, name
    TABLE[name] = (path, index)


for _i, _axis in enumerate("XYZ"):
    _add(f"MAG_REF_{_axis}", "mag_ref_ned_gauss", _i)
_add("GYRO_CAL_S", "gyro_cal_s")
for _i in range(6):
    _add(f"FLTMODE{_i + 1}", "flight_modes", _i)
_add("OBS_TYPE", "observer.kind")
for _f in ("k1", "k2", "k3", "k4", "kb", "delta"):
    _add(f"OBSC_{_f.upper()}", f"observer.conditioned.{_f}")
for _f in ("k1", "k2", "ki"):
    _add(f"OBSS_{_f.upper()}", f"observer.standard.{_f}")
for _i, _axis in enumerate("XYZ"):
    _add(f"ATT_GAMMA_{_axis}", "attitude.gamma_n_m_s", _i)
_add("ATT_ALPHA", "attitude.alpha_n_m")
for _name, _f in (("ALT_KP", "kp_1_s2"), ("ALT_KD", "kd_1_s"), ("ALT_KI", "ki_1_s3"),
                  ("ALT_IMAX", "integral_limit_m_s2"), ("ALT_ACC_MAX", "accel_limit_m_s2"),
                  ("ALT_FILT_TC", "filter_time_constant_s"), ("ALT_CLIMB_MAX", "max_climb_rate_m_s"),
                  ("ALT_DEADBAND", "stick_deadband"), ("ALT_SONAR_TMO", "sonar_timeout_s")):
    _add(_name, f"altitude.{_f}")
_add("STB_TILT_MAX", "stabilize.max_tilt_deg")
_add("STB_YAWRATE_MAX", "stabilize.max_yaw_rate_deg_s")
for _i in range(4):
    _add(f"RC{_i + 1}_MIN", "rc.min_us", _i)
    _add(f"RC{_i + 1}_TRIM", "rc.centre_us", _i)
    _add(f"RC{_i + 1}_MAX", "rc.max_us", _i)
_add("RC_DEADBAND", "rc.deadband")
_add("ARM_TILT_MAX", "arming.max_tilt_deg")
_add("ARM_THR_MAX", "arming.max_throttle")
_add("ARM_HOLD_S", "arming.stick_hold_s")
for _name, _f in (("LAND_SPEED", "descent_rate_m_s"), ("LAND_SPEED_LOW", "final_descent_rate_m_s"),
                  ("LAND_ALT_LOW", "final_height_m"), ("LAND_TD_ALT", "touchdown_height_m"),
                  ("LAND_TD_HOLD", "touchdown_hold_s")):
    _add(_name, f"land.{_f}")
for _i, _axis in enumerate("XYZ"):
    _add(f"MAGCAL_E_{_axis}", "mag_calibration.scale", _i)
    _add(f"MAGCAL_RHO_{_axis}", "mag_calibration.misalignment_rad", _i)
    _add(f"MAGCAL_XI_{_axis}", "mag_calibration.offset_gauss", _i)
_add("FS_SETPT_TMO", "failsafe.setpoint_timeout_s")
_add("FS_GCS_TMO", "failsafe.gcs_timeout_s")
_add("FS_RCOVR_TMO", "failsafe.rc_override_timeout_s")
READ_ONLY = {"SCHED_LOOP_HZ": "loop_rate_hz", "SCHED_MAG_HZ": "mag_rate_hz",
             "SCHED_SONAR_HZ": "sonar_rate_hz"}
NAMES = tuple(TABLE) + tuple(READ_ONLY)


def _get_path(obj, path: str):
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def _replace_path(obj, path: str, value):
    head, _, rest = path.partition(".")
    if not rest:
        return dataclasses.replace(obj, **{head: value})
    return dataclasses.replace(obj, **{head: _replace_path(getattr(obj, head), rest, value)})


def _field_type(path: str):
    obj = FirmwareParams
    for part in path.split("."):
        obj = typing.get_type_hints(obj)[part]
    return obj


def get(params: FirmwareParams, name: str) -> float:
    """A parameter's value as the float PARAM_VALUE carries."""
    if name in READ_ONLY:
        return float(getattr(params, READ_ONLY[name]))
    path, index = TABLE[name]
    value = _get_path(params, path)
    if index is not None:
        value = value[index]
    if isinstance(value, str):
        return float(_KINDS.index(value))
    return float(value)


def with_value(params: FirmwareParams, name: str, value: float) -> FirmwareParams:
    """A new FirmwareParams with one parameter changed; ConfigError if invalid."""
    if name in READ_ONLY:
        raise ConfigError("<param>", name, "read-only: takes effect only at boot")
    if name not in TABLE:
        raise ConfigError("<param>", name, "unknown parameter")
    if not math.isfinite(value):
        raise ConfigError("<param>", name, f"expected a finite number, got {value!r}")
    path, index = TABLE[name]
    tp = _field_type(path)
    elem = typing.get_args(tp)[0] if index is not None else tp
    if elem is str:
        if value not in (0.0, 1.0):
            raise ConfigError("<param>", name, "expected 0 (conditioned) or 1 (standard)")
        new = _KINDS[int(value)]
    elif elem is int:
        if value != int(value):
            raise ConfigError("<param>", name, f"expected an integer, got {value!r}")
        new = int(value)
    else:
        new = float(value)
    if index is not None:
        old = list(_get_path(params, path))
        old[index] = new
        new = tuple(old)
    # Re-validate the whole table through the schema (bounds and cross-field rules).
    candidate = _replace_path(params, path, new)
    return from_dict(to_dict(candidate), FirmwareParams, source="<param>")


@dataclass
class ParamStore:
    """Current parameters plus their EEPROM file."""
    params: FirmwareParams
    path: Path | None = None

    @classmethod
    def open(cls, params: FirmwareParams, path: str | Path | None) -> "ParamStore":
        store = cls(params, Path(path) if path else None)
        if store.path and store.path.exists():
            store.params = store._load(store.path)
        return store

    def _load(self, path: Path) -> FirmwareParams:
        params = self.params
        for lineno, line in enumerate(path.read_text().splitlines(), 1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            name, sep, value = (x.strip() for x in line.partition("="))
            if not sep:
                raise ConfigError(str(path), f"line {lineno}", "expected NAME = VALUE")
            try:
                params = with_value(params, name, float(value))
            except ValueError as exc:
                raise ConfigError(str(path), f"line {lineno} ({name})", str(exc)) from None
        return params

    def set(self, name: str, value: float) -> FirmwareParams:
        self.params = with_value(self.params, name, value)
        if self.path:
            self._save()
        return self.params

    def _save(self) -> None:
        """Write every parameter, atomically: a crash never leaves half a file."""
        lines = [f"{name} = {get(self.params, name)!r}" for name in TABLE]
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=".eeprom.")
        with os.fdopen(fd, "w") as f:
            f.write("# firmware_sim EEPROM: parameters set over MAVLink\n" + "\n".join(lines) + "\n")
        os.replace(tmp, self.path)
