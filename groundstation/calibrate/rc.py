"""RC transmitter calibration (thesis 3.2.1): each stick's minimum, centre and maximum.

The thesis reads the receiver's pulse widths while the pilot moves each stick
to its ends, and notes that roll and pitch (and yaw) spring back to a centre
that is the "0" of the desired angle, while the throttle does not.  The
firmware maps ``min..centre..max`` to ``-1..0..1`` and full deflection to
``max_tilt_deg`` (20 deg, ``[stabilize]``), so an end point that is too wide
means the stick never reaches 20 deg and one that is too narrow clips early.

The procedure this module scores (channels roll, pitch, throttle, yaw):

1. the pilot moves every stick to all its ends, for as long as they like;
2. then lets the sticks spring back and leaves them for the last ``rest_s``
   seconds (throttle anywhere).

From RC_CHANNELS: *min/max* are the extremes, made robust to the PPM
decoder's jitter (a few us frame to frame) by taking the median of the
readings within ``jitter_us`` of the extreme, so one noisy frame cannot widen
the range; *centre* of roll, pitch and yaw is the median over the rest window,
which must be still (spread at most ``4 jitter_us``); the throttle has no
centre, and the firmware needs ``min < centre < max``, so its centre is the
midpoint.  A channel that moved less than ``min_travel_us`` (a stick nobody
touched) is an error, as is a centre not strictly inside its range.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CHANNELS = ("roll", "pitch", "throttle", "yaw")
THROTTLE = 2


class RcCalibrationError(ValueError):
    """The recording does not give a usable transmitter calibration."""


@dataclass(frozen=True)
class RcCalibration:
    min_us: tuple[int, int, int, int]
    centre_us: tuple[int, int, int, int]
    max_us: tuple[int, int, int, int]

    def as_table(self) -> dict:
        return {"min_us": list(self.min_us), "centre_us": list(self.centre_us),
                "max_us": list(self.max_us)}

    def params(self) -> dict[str, float]:
        """The RCn_MIN / RCn_TRIM / RCn_MAX parameters (ArduPilot's names)."""
        out = {}
        for i in range(4):
            out[f"RC{i + 1}_MIN"] = float(self.min_us[i])
            out[f"RC{i + 1}_TRIM"] = float(self.centre_us[i])
            out[f"RC{i + 1}_MAX"] = float(self.max_us[i])
        return out


def _robust_extreme(values: np.ndarray, lowest: bool, jitter_us: int) -> int:
    if lowest:
        near = values[values <= values.min() + jitter_us]
    else:
        near = values[values >= values.max() - jitter_us]
    return int(round(float(np.median(near))))


def calibrate(t_s, channels_us, *, rest_s: float = 1.0, jitter_us: int = 2,
              min_travel_us: int = 400) -> RcCalibration:
    """Calibration from ``t_s`` (N,) and ``channels_us`` (N, >=4) recorded by the procedure."""
    t = np.asarray(t_s, dtype=float)
    ch = np.asarray(channels_us, dtype=float)
    if ch.ndim != 2 or ch.shape[1] < 4 or len(t) != len(ch):
        raise RcCalibrationError(f"expected N times and N x 4 channels, got {t.shape} and {ch.shape}")
    if len(t) < 10:
        raise RcCalibrationError(f"only {len(t)} RC_CHANNELS messages: is the RC stream on?")
    ch = ch[:, :4]
    valid = np.all((ch >= 800) & (ch <= 2200), axis=1)   # 0 / 65535: no signal
    if not valid.all():
        t, ch = t[valid], ch[valid]
        if len(t) < 10:
            raise RcCalibrationError("no valid RC pulses (800-2200 us): is the transmitter on?")
    if t[-1] - t[0] < rest_s * 2:
        raise RcCalibrationError(f"recording is {t[-1] - t[0]:.1f} s long; need more than "
                                 f"{2 * rest_s:g} s (sticks, then {rest_s:g} s at rest)")
    rest = t >= t[-1] - rest_s
    lo, mid, hi = [], [], []
    for i, name in enumerate(CHANNELS):
        v = ch[:, i]
        a, b = _robust_extreme(v, True, jitter_us), _robust_extreme(v, False, jitter_us)
        if b - a < min_travel_us:
            raise RcCalibrationError(f"channel {i + 1} ({name}) moved only {a}..{b} us "
                                     f"(< {min_travel_us} us): move every stick to both ends")
        if i == THROTTLE:
            c = (a + b) // 2
        else:
            r = v[rest]
            if r.max() - r.min() > 4 * jitter_us:
                raise RcCalibrationError(
                    f"channel {i + 1} ({name}) was moving in the last {rest_s:g} s "
                    f"({int(r.min())}..{int(r.max())} us): let the sticks centre and wait")
            c = int(round(float(np.median(r))))
            if not a < c < b:
                raise RcCalibrationError(f"channel {i + 1} ({name}): centre {c} us is not inside "
                                         f"{a}..{b} us: release the stick at the end")
        lo.append(a)
        mid.append(c)
        hi.append(b)
    return RcCalibration(tuple(lo), tuple(mid), tuple(hi))


def describe(cal: RcCalibration) -> str:
    lines = ["channel     min  centre   max"]
    for i, name in enumerate(CHANNELS):
        lines.append(f"{i + 1} {name:<8} {cal.min_us[i]:5d} {cal.centre_us[i]:6d} {cal.max_us[i]:5d}")
    return "\n".join(lines)


def collect(client, duration_s: float, *, rate_hz: float = 50.0, progress=None):
    """``(t_s, channels)`` from RC_CHANNELS over ``duration_s`` (vehicle time, s)."""
    import sys
    import threading
    import time
    rows, lock = [], threading.Lock()

    def sink(msg, _t=None):
        if msg.get_type() == "RC_CHANNELS" and msg.get_srcSystem() == client.target_system:
            with lock:
                rows.append((msg.time_boot_ms / 1000.0,
                             msg.chan1_raw, msg.chan2_raw, msg.chan3_raw, msg.chan4_raw))
    progress = sys.stderr if progress is None else progress
    client.add_listener(sink)
    try:
        client.request_message_interval("RC_CHANNELS", rate_hz)
        end = time.monotonic() + duration_s
        while (left := end - time.monotonic()) > 0:
            phase = "move every stick to its ends" if left > 3.0 else "release the sticks"
            with lock:
                last = rows[-1][1:] if rows else ()
            progress.write(f"\rrc {left:5.1f} s  {phase:<30} {' '.join(map(str, last)):<24}")
            progress.flush()
            time.sleep(0.1)
    finally:
        client.remove_listener(sink)
        progress.write("\n")
    with lock:
        data = np.array(rows, dtype=float).reshape(-1, 5)
    return data[:, 0], data[:, 1:]
