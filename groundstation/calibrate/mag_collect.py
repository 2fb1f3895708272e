"""Collecting magnetometer readings from the vehicle while someone turns it (thesis 3.2.2).

The vehicle streams SCALED_IMU (requested at the magnetometer's 50 Hz); each
new message is one reading.  Our firmware reports the field *after* its own
calibration (3.2) as ArduPilot does, so the collector asks for the vehicle's
``MAGCAL_*`` parameters first and undoes them with (3.1),
``m~ = K_m m + xi``: the fit needs what the chip reads, and the vehicle's
state is never changed to get it (nothing to restore if the session dies).
``assume_raw`` skips that for a vehicle whose stream is already raw.

A progress bar on stderr shows the count and the live coverage of the sphere
of directions (:func:`groundstation.calibrate.mag.sample_coverage`, the same
measure the fit checks), so the person turning the vehicle sees when to stop.
The stream may be a real APM or ``firmware-sim --tumble`` (a scripted hand).
"""
from __future__ import annotations

import sys
import threading
import time

import numpy as np

from flightmath.magnetometer_model import CALIBRATION_FIELDS, CALIBRATION_PARAMS

from .mag import MIN_COVERAGE, MIN_SAMPLES, CalibrationError, MagCalibration, sample_coverage

PARAM_NAMES = CALIBRATION_PARAMS          # {"scale": ("MAGCAL_E_X", ...), ...}
MAG_RATE_HZ = 50.0


def calibration_params(cal: MagCalibration) -> dict[str, float]:
    """``{MAGCAL_E_X: .., ...}``: the parameters that carry a calibration."""
    out = {}
    for field, names in PARAM_NAMES.items():
        for name, value in zip(names, getattr(cal, field)):
            out[name] = float(value)
    return out


def read_vehicle_calibration(client, timeout_s: float = 3.0) -> MagCalibration:
    """The calibration the vehicle applies now, from its MAGCAL_* parameters."""
    from flightmath.mavlink_codec import mavlink
    names = [n for group in PARAM_NAMES.values() for n in group]
    deadline = time.monotonic() + timeout_s
    while True:
        have = client.params
        missing = [n for n in names if n not in have]
        if not missing:
            break
        if time.monotonic() > deadline:
            raise CalibrationError(
                f"the vehicle did not report {', '.join(missing)} within {timeout_s:g} s, so its "
                "magnetometer stream cannot be turned back into raw readings; if SCALED_IMU "
                "is raw on this vehicle, pass --assume-raw")
        for n in missing:
            client.send(mavlink.MAVLink_param_request_read_message(
                client.target_system, client.target_component, n.encode(), -1))
        time.sleep(0.2)
    return MagCalibration(*(tuple(float(have[n]) for n in PARAM_NAMES[f])
                            for f in CALIBRATION_FIELDS))


class SampleSink:
    """Turns SCALED_IMU messages into raw readings in gauss (thread-safe)."""

    def __init__(self, vehicle_cal: MagCalibration | None, target_system: int = 1):
        self.vehicle_cal = vehicle_cal
        self.target_system = target_system
        self._lock = threading.Lock()
        self._rows: list[tuple[float, float, float]] = []
        self._last_t: int | None = None

    def __call__(self, msg, _t_host=None) -> None:
        if msg.get_type() != "SCALED_IMU" or msg.get_srcSystem() != self.target_system:
            return
        if msg.time_boot_ms == self._last_t:     # the same reading sent twice
            return
        self._last_t = msg.time_boot_ms
        row = (msg.xmag / 1000.0, msg.ymag / 1000.0, msg.zmag / 1000.0)   # mG -> G
        with self._lock:
            self._rows.append(row)

    def __len__(self) -> int:
        with self._lock:
            return len(self._rows)

    def samples(self) -> np.ndarray:
        with self._lock:
            m = np.array(self._rows, dtype=float).reshape(-1, 3)
        if self.vehicle_cal is not None and len(m):
            m = self.vehicle_cal.distort(m)          # (3.1): undo the vehicle's (3.2)
        return m


def progress_line(n: int, target: int, cov: float, need: float, width: int = 30) -> str:
    done = min(1.0, n / target) if target else 1.0
    bar = "#" * int(round(done * width))
    return (f"\rmag [{bar:<{width}}] {n:5d}/{target} samples  coverage {cov:4.0%} "
            f"(need {need:.0%})")


def collect(client, *, n_samples: int = MIN_SAMPLES, min_coverage: float = MIN_COVERAGE,
            timeout_s: float = 180.0, assume_raw: bool = False, progress="stderr",
            poll_s: float = 0.25) -> np.ndarray:
    """Readings ``(N, 3)`` in gauss, once ``n_samples`` and ``min_coverage`` are
    reached or ``timeout_s`` passed (the fit then says what is missing).
    ``progress``: a text stream, None for quiet, or stderr as it is at the call."""
    if progress == "stderr":
        progress = sys.stderr
    vehicle_cal = None if assume_raw else read_vehicle_calibration(client)
    sink = SampleSink(vehicle_cal, client.target_system)
    client.add_listener(sink)
    try:
        client.request_message_interval("SCALED_IMU", MAG_RATE_HZ)
        deadline = time.monotonic() + timeout_s
        cov = 0.0
        while True:
            m = sink.samples()
            cov = sample_coverage(m) if len(m) >= 50 else 0.0
            if progress is not None:
                progress.write(progress_line(len(m), n_samples, cov, min_coverage))
                progress.flush()
            if len(m) >= n_samples and cov >= min_coverage:
                break
            if time.monotonic() > deadline:
                break
            time.sleep(poll_s)
    finally:
        client.remove_listener(sink)
        if progress is not None:
            progress.write("\n")
            progress.flush()
    return sink.samples()
