"""The firmware's parameters as the MAVLink parameter protocol sees them.

Every gain and setting of :class:`FirmwareParams` has an ArduPilot-style name
(at most 16 characters) and a place in the schema.  A value set over the link
is checked against the schema's own bounds and cross-field rules (by building
the new frozen ``FirmwareParams``), so the TOML loader and the link can never
disagree about what is valid.  Values that only take effect at boot (loop and
sensor rates) are listed read-only.

:class:`ParamStore` also keeps the values the way the APM's EEPROM would:
a small TOML-like ``name = value`` file, rewritten atomically after each change
by a writer thread (saves coalesce and never run in the 100 Hz tick) and
applied over the configuration at the next start *as one set*: values that are
only consistent together (RC1_TRIM = 1700 with RC1_MIN = 1600) load whatever
their order in the file.  A file that cannot be applied does not stop the
boot: the vehicle starts on the configuration's values and says so loudly.

A single PARAM_SET is checked cheaply: the one value against its schema field
(the loader's own check, :func:`flightmath.params._convert`), then the
cross-field rules by rebuilding the frozen dataclasses on its path (their
``__post_init__``).  The other values were valid already.  The full loader
costs ~6 ms a call (``typing.get_type_hints`` re-evaluates every string
annotation of every table); that is for the boot only.
"""
from __future__ import annotations

import atexit
import dataclasses
import math
import sys
import threading
import typing
from dataclasses import dataclass
from pathlib import Path

from flightmath import atomic_file
from flightmath.magnetometer_model import CALIBRATION_FIELDS, CALIBRATION_PARAMS
from flightmath.params import ConfigError, _convert, from_dict, to_dict

from .config import FirmwareParams
from .observer import KINDS

# OBS_TYPE: the observer kind as its index in the schema's own list (0 conditioned, ...).
_KINDS = KINDS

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
for _i in range(3):                       # MAGCAL_E_X, MAGCAL_RHO_X, MAGCAL_XI_X, MAGCAL_E_Y, ...
    for _f in CALIBRATION_FIELDS:
        _add(CALIBRATION_PARAMS[_f][_i], f"mag_calibration.{_f}", _i)
_add("FS_SETPT_TMO", "failsafe.setpoint_timeout_s")
_add("FS_GCS_TMO", "failsafe.gcs_timeout_s")
_add("FS_RCOVR_TMO", "failsafe.rc_override_timeout_s")
for _name, _f in (("ANGLE_MAX", "angle_max_deg"), ("FS_CRASH_CHECK", "crash_check"),
                  ("CRASH_ANG_ERR", "crash_angle_err_deg"), ("CRASH_CLIMB_MIN", "crash_climb_min_m_s"),
                  ("CRASH_TIME", "crash_time_s"), ("GUID_TILT_MAX", "guided_tilt_max_deg"),
                  ("GUID_THR_MIN", "guided_thrust_min"), ("GUID_THR_MAX", "guided_thrust_max"),
                  ("EST_INNOV_MAX", "est_innov_max_deg"), ("EST_FILT_S", "est_filter_s")):
    _add(_name, f"safety.{_f}")
READ_ONLY = {"SCHED_LOOP_HZ": "loop_rate_hz", "SCHED_MAG_HZ": "mag_rate_hz",
             "SCHED_SONAR_HZ": "sonar_rate_hz"}
NAMES = tuple(TABLE) + tuple(READ_ONLY)


def _get_path(obj, path: str):
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def _replace_path(obj, path: str, value):
    """``obj`` with the field at ``path`` replaced; a cross-field rule's
    ConfigError comes out keyed from ``obj`` (``rc.centre_us[0]``)."""
    head, _, rest = path.partition(".")
    if rest:
        try:
            value = _replace_path(getattr(obj, head), rest, value)
        except ConfigError as exc:
            raise ConfigError(exc.source, f"{head}.{exc.key}", exc.problem) from None
    return dataclasses.replace(obj, **{head: value})


def _field_info(path: str):
    """(element type, schema metadata) of a dotted field; evaluated once per name."""
    obj, meta = FirmwareParams, {}
    for part in path.split("."):
        meta = dict(next(f.metadata for f in dataclasses.fields(obj) if f.name == part))
        obj = typing.get_type_hints(obj)[part]
    return obj, meta


# name -> (path, index, element type, metadata): the schema lookups a PARAM_SET
# needs, done at import instead of in the tick.
_FIELDS = {}
for _name, (_path, _index) in TABLE.items():
    _tp, _meta = _field_info(_path)
    _FIELDS[_name] = (_path, _index, typing.get_args(_tp)[0] if _index is not None else _tp, _meta)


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


def _typed(name: str, value) -> object:
    """The float a PARAM_SET carries as the field's own type, checked against its spec."""
    if name in READ_ONLY:
        raise ConfigError("<param>", name, "read-only: takes effect only at boot")
    if name not in TABLE:
        raise ConfigError("<param>", name, "unknown parameter")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError("<param>", name, f"expected a number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise ConfigError("<param>", name, f"expected a finite number, got {value!r}")
    path, index, elem, meta = _FIELDS[name]
    if elem is str:
        if not (value == int(value) and 0 <= value < len(_KINDS)):
            raise ConfigError("<param>", name, "expected " + ", ".join(
                f"{i} ({k})" for i, k in enumerate(_KINDS)))
        return _KINDS[int(value)]
    if elem is int:
        if value != int(value):
            raise ConfigError("<param>", name, f"expected an integer, got {value!r}")
        value = int(value)
    else:
        value = float(value)
    key = path if index is None else f"{path}[{index}]"
    try:
        return _convert(value, elem, meta, "<param>", key)
    except ConfigError as exc:
        raise ConfigError("<param>", name, exc.problem) from None


def with_value(params: FirmwareParams, name: str, value: float) -> FirmwareParams:
    """A new FirmwareParams with one parameter changed; ConfigError if the value
    is out of its range or makes the set inconsistent (the reason names the rule)."""
    new = _typed(name, value)
    path, index, _, _ = _FIELDS[name]
    if index is not None:
        old = list(_get_path(params, path))
        old[index] = new
        new = tuple(old)
    # dataclasses.replace rebuilds each table on the path, so every __post_init__
    # (cross-field rule) that could see this value runs.
    try:
        return _replace_path(params, path, new)
    except ConfigError as exc:
        raise ConfigError("<param>", name, f"{exc.key}: {exc.problem}") from None


def with_values(params: FirmwareParams, values: dict[str, float], *,
                source: str = "<param>") -> FirmwareParams:
    """Every value applied at once, then the whole set validated once: the
    result does not depend on the order of ``values``."""
    data = to_dict(params)
    for name, value in values.items():
        new = _typed(name, value)
        path, index, _, _ = _FIELDS[name]
        *tables, leaf = path.split(".")
        node = data
        for t in tables:
            node = node[t]
        if index is not None:
            node[leaf][index] = new
        else:
            node[leaf] = new
    return from_dict(data, FirmwareParams, source=source)


def parse_eeprom(text: str, source: str) -> dict[str, float]:
    """``NAME = VALUE`` lines into a dict; ConfigError naming the line."""
    values = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        name, sep, value = (x.strip() for x in line.partition("="))
        if not sep:
            raise ConfigError(source, f"line {lineno}", "expected NAME = VALUE")
        if name not in TABLE:
            raise ConfigError(source, f"line {lineno} ({name})", "unknown or read-only parameter")
        try:
            values[name] = float(value)
        except ValueError:
            raise ConfigError(source, f"line {lineno} ({name})", f"not a number: {value!r}") from None
    return values


class EepromWriter:
    """Saves parameter snapshots off the loop: the newest wins (coalescing), each
    write is a temporary file renamed over the old one (a kill -9 mid-write leaves
    the old file or the new one, never half of one)."""

    def __init__(self, path: Path):
        self.path = path
        self._cond = threading.Condition()
        self._pending: FirmwareParams | None = None
        self._submitted = self._written = 0
        self.writes = 0
        self.errors: list[str] = []           # OSError texts (disk full, folder gone)
        self._thread: threading.Thread | None = None
        atexit.register(self.flush)

    def submit(self, params: FirmwareParams) -> None:
        with self._cond:
            self._pending = params
            self._submitted += 1
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="eeprom-writer", daemon=True)
                self._thread.start()
            self._cond.notify_all()

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until everything submitted is on disk (or failed); False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: self._written >= self._submitted, timeout_s)

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._pending is not None)
                params, self._pending = self._pending, None
                upto = self._submitted
            try:
                _save(self.path, params)
                self.writes += 1
            except OSError as exc:
                self.errors.append(str(exc))
            with self._cond:
                self._written = upto
                self._cond.notify_all()


def _save(path: Path, params: FirmwareParams) -> None:
    """Write every parameter, atomically: a crash never leaves half a file (an
    ``OSError`` on failure, which the writer thread records)."""
    lines = [f"{name} = {get(params, name)!r}" for name in TABLE]
    atomic_file.write_text(
        path, "# firmware_sim EEPROM: parameters set over MAVLink\n" + "\n".join(lines) + "\n")


@dataclass
class ParamStore:
    """Current parameters plus their EEPROM file."""
    params: FirmwareParams
    path: Path | None = None
    # Why the EEPROM was not applied at boot (the vehicle runs on the defaults), or None.
    boot_problem: str | None = None

    def __post_init__(self):
        self._writer = EepromWriter(self.path) if self.path else None

    @classmethod
    def open(cls, params: FirmwareParams, path: str | Path | None) -> "ParamStore":
        store = cls(params, Path(path) if path else None)
        if store.path and store.path.exists():
            try:
                values = parse_eeprom(store.path.read_bytes().decode("utf-8"), str(store.path))
                store.params = with_values(params, values, source=str(store.path))
            except (ConfigError, OSError, UnicodeDecodeError) as exc:
                # Never refuse to boot over a saved file: fly the configuration's
                # values, and say so where a person will see it.
                store.boot_problem = f"EEPROM ignored, booted on defaults: {exc}"
                print(f"firmware: {store.boot_problem}", file=sys.stderr, flush=True)
        return store

    def set(self, name: str, value: float) -> FirmwareParams:
        self.params = with_value(self.params, name, value)
        if self._writer is not None:
            self._writer.submit(self.params)
        return self.params

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait for the EEPROM writer (tests, shutdown)."""
        return self._writer.flush(timeout_s) if self._writer is not None else True

    @property
    def save_errors(self) -> list[str]:
        return self._writer.errors if self._writer is not None else []
