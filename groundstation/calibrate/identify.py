"""Model parameters from experiments (thesis 4.4): the thrust constant b and the torque constant kappa.

**b from a logged hover (4.4.3).**  (4.16) ``T = b sum_i w_i^2``; in a steady
hover the thrust's vertical part carries the weight, ``m g = b sum_i w_i^2
cos(roll) cos(pitch)``, so ``b = m g / mean(sum_i w_i^2 cos roll cos pitch)``
over a hover segment.  The thesis's (4.17), ``b = T / (4 w^2)``, is the same
with four equal speeds; summing the four squares does not need that
assumption, and the tilt factor (about 1 at a hover) is kept because it is
free.  The rotor speeds come from the ESC pulses in SERVO_OUTPUT_RAW via the
throttle curve (4.15), ``w = (PWM - PWM_min)/(PWM_max - PWM_min) w_max``.  Like
the thesis (three hovers, averaged) the estimate is made per segment and
averaged; the spread between segments is reported.

A *steady hover* is found in the telemetry of the same log: at every sonar
reading (DISTANCE_SENSOR) the climb rate is the slope of a straight line
through the readings of the surrounding ``window_s``; the vehicle hovers
where that is below ``max_climb_m_s``, the sonar reads at least
``min_height_m`` (on the ground the gear, not the rotors, carries the weight),
the tilt (ATTITUDE) is below ``max_tilt_deg`` and every motor runs above
idle.  Runs of such readings at least ``min_segment_s`` long are segments.
Times are the vehicle's own (``time_boot_ms``/``time_usec``), so link delay
and jitter do not matter.  Bias this leaves: a mean vertical acceleration
``a`` over a segment biases b by ``a/g`` (0.1 m/s climb-rate change over
2 s is 0.5 %).

**kappa from a torque measurement (4.4.4).**  (4.18) ``Q_i = kappa w_i^2``;
with ``n`` equal rotors turning the same way the stand measures
``Q = n kappa w^2``, so ``kappa = Q / (n w^2)``: the corrected (4.19) (the
thesis prints ``Q/(4 w)``, which lost the square; see DESIGN.md errata).
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from flightmath.mavlink_codec import make_codec
from flightmath.vehicle import GRAVITY_M_S2, Rotors, omega_from_pwm

from ..link.tlog import read_tlog


class IdentifyError(ValueError):
    """The data cannot give the parameter; the message says what is missing."""


@dataclass(frozen=True)
class HoverCriteria:
    window_s: float = 1.0
    max_climb_m_s: float = 0.1
    min_height_m: float = 0.3
    max_tilt_deg: float = 5.0
    min_segment_s: float = 2.0
    idle_margin_us: int = 50


@dataclass
class FlightLog:
    """The series of one vehicle that :func:`thrust_constant` needs (vehicle time, s)."""
    servo_t: np.ndarray
    servo_us: np.ndarray                       # (N, 4)
    sonar_t: np.ndarray
    sonar_m: np.ndarray
    att_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    roll: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pitch: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True)
class Segment:
    t0_s: float
    t1_s: float
    b: float
    mean_sum_w2: float
    n_servo: int


@dataclass(frozen=True)
class ThrustResult:
    b: float
    std_between_segments: float
    segments: tuple[Segment, ...]
    mass_kg: float


def _unwrap_u32(t: np.ndarray) -> np.ndarray:
    out = t.astype(float).copy()
    jumps = np.flatnonzero(np.diff(out) < -2.0 ** 31)
    for j in jumps:
        out[j + 1:] += 2.0 ** 32
    return out


def read_flight_log(path) -> FlightLog:
    """The vehicle's SERVO_OUTPUT_RAW, DISTANCE_SENSOR and ATTITUDE from a ``.tlog``.

    The vehicle is the sender of most SERVO_OUTPUT_RAW (a tlog also holds what
    the ground station sent, and maybe other components)."""
    codec = make_codec(255, 0)
    msgs = []
    try:
        packets = read_tlog(path)
    except FileNotFoundError:
        raise IdentifyError(f"{path}: file not found") from None
    except ValueError as exc:
        text = str(exc)
        raise IdentifyError(text if text.startswith(str(path)) else f"{path}: {text}") from None
    for _t_us, packet in packets:
        for msg in codec.parse_buffer(packet) or []:
            if msg.get_type() != "BAD_DATA":
                msgs.append(msg)
    senders = Counter((m.get_srcSystem(), m.get_srcComponent()) for m in msgs
                      if m.get_type() == "SERVO_OUTPUT_RAW")
    if not senders:
        raise IdentifyError(f"{path}: no SERVO_OUTPUT_RAW messages: log with the RC_CHANNELS "
                            "stream on (it carries the motor pulses)")
    vehicle = senders.most_common(1)[0][0]
    mine = [m for m in msgs if (m.get_srcSystem(), m.get_srcComponent()) == vehicle]
    servo = [m for m in mine if m.get_type() == "SERVO_OUTPUT_RAW"]
    sonar = [m for m in mine if m.get_type() == "DISTANCE_SENSOR"]
    att = [m for m in mine if m.get_type() == "ATTITUDE"]
    if not sonar:
        raise IdentifyError(f"{path}: no DISTANCE_SENSOR messages: the hover finder needs the "
                            "sonar height (EXTRA3 stream)")
    servo_t = _unwrap_u32(np.array([m.time_usec for m in servo], dtype=float)) / 1e6
    servo_us = np.array([[m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw] for m in servo],
                        dtype=float)
    ok = np.array([0 < m.current_distance and m.min_distance <= m.current_distance <= m.max_distance
                   for m in sonar])
    sonar_t = np.array([m.time_boot_ms for m in sonar], dtype=float)[ok] / 1e3
    sonar_m = np.array([m.current_distance for m in sonar], dtype=float)[ok] / 100.0
    log = FlightLog(servo_t, servo_us, sonar_t, sonar_m)
    if att:
        log.att_t = np.array([m.time_boot_ms for m in att], dtype=float) / 1e3
        log.roll = np.array([m.roll for m in att], dtype=float)
        log.pitch = np.array([m.pitch for m in att], dtype=float)
    return log


def _tilt_cos(log: FlightLog, t: np.ndarray) -> np.ndarray:
    """``cos(roll) cos(pitch)`` at times ``t`` (1 where the log has no attitude)."""
    if len(log.att_t) == 0:
        return np.ones(len(t))
    c = np.cos(log.roll) * np.cos(log.pitch)
    return np.interp(t, log.att_t, c)


def climb_rates(t: np.ndarray, h: np.ndarray, window_s: float) -> np.ndarray:
    """Slope of a least-squares line through the readings within ``window_s / 2`` of each."""
    out = np.full(len(t), np.nan)
    lo = np.searchsorted(t, t - window_s / 2, "left")
    hi = np.searchsorted(t, t + window_s / 2, "right")
    for i in range(len(t)):
        tt, hh = t[lo[i]:hi[i]], h[lo[i]:hi[i]]
        if len(tt) >= 4 and tt[-1] - tt[0] >= 0.5 * window_s:
            tc = tt - tt.mean()
            out[i] = float(tc @ (hh - hh.mean()) / (tc @ tc))
    return out


def hover_segments(log: FlightLog, rotors: Rotors,
                   crit: HoverCriteria = HoverCriteria()) -> list[tuple[float, float]]:
    """``[(t0, t1), ...]`` of steady hover (see the module docstring)."""
    t, h = log.sonar_t, log.sonar_m
    if len(t) < 4 or len(log.servo_t) == 0:
        return []
    rate = climb_rates(t, h, crit.window_s)
    tilt_ok = _tilt_cos(log, t) >= math.cos(math.radians(crit.max_tilt_deg))
    idx = np.clip(np.searchsorted(log.servo_t, t), 0, len(log.servo_t) - 1)
    running = np.all(log.servo_us[idx] >= rotors.pwm_min_us + crit.idle_margin_us, axis=1)
    steady = (np.abs(np.nan_to_num(rate, nan=np.inf)) <= crit.max_climb_m_s) \
        & (h >= crit.min_height_m) & tilt_ok & running
    segments, i, n = [], 0, len(t)
    while i < n:
        if not steady[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and steady[j + 1] and t[j + 1] - t[j] <= 0.5:
            j += 1
        if t[j] - t[i] >= crit.min_segment_s:
            segments.append((float(t[i]), float(t[j])))
        i = j + 1
    return segments


def thrust_constant(log: FlightLog, mass_kg: float, rotors: Rotors,
                    crit: HoverCriteria = HoverCriteria(), source: str = "log") -> ThrustResult:
    """(4.16)-(4.17) per hover segment, averaged over the segments."""
    segs = hover_segments(log, rotors, crit)
    if not segs:
        raise IdentifyError(
            f"{source}: no steady hover found: need {crit.min_segment_s:g} s with the sonar at "
            f">= {crit.min_height_m:g} m, |climb rate| <= {crit.max_climb_m_s:g} m/s, tilt <= "
            f"{crit.max_tilt_deg:g} deg and all motors above idle (sonar readings: {len(log.sonar_t)}, "
            f"highest {float(np.max(log.sonar_m)) if len(log.sonar_m) else 0:.2f} m)")
    out = []
    for t0, t1 in segs:
        sel = (log.servo_t >= t0) & (log.servo_t <= t1)
        if sel.sum() < 3:
            continue
        w = np.array([omega_from_pwm(p, rotors) for p in log.servo_us[sel]])     # (4.15)
        sum_w2 = np.sum(w * w, axis=1) * _tilt_cos(log, log.servo_t[sel])       # (4.16)
        mean = float(np.mean(sum_w2))
        out.append(Segment(t0, t1, mass_kg * GRAVITY_M_S2 / mean, mean, int(sel.sum())))  # (4.17)
    if not out:
        raise IdentifyError(f"{source}: hover segments found but no SERVO_OUTPUT_RAW inside them "
                            "(request the RC_CHANNELS stream at a few Hz or more)")
    bs = np.array([s.b for s in out])
    return ThrustResult(float(bs.mean()), float(bs.std(ddof=1)) if len(bs) > 1 else 0.0,
                        tuple(out), mass_kg)


@dataclass(frozen=True)
class TorqueResult:
    kappa: float
    std: float
    per_measurement: tuple[float, ...]
    rotors: int


def torque_constant(torque_n_m, omega_rad_s, rotors: int = 4) -> TorqueResult:
    """Corrected (4.19): ``kappa = Q / (n w^2)`` per measurement, then the mean."""
    q = np.atleast_1d(np.asarray(torque_n_m, dtype=float))
    w = np.atleast_1d(np.asarray(omega_rad_s, dtype=float))
    if q.shape != w.shape or q.ndim != 1 or len(q) == 0:
        raise IdentifyError(f"need matching torque and speed lists, got {q.shape} and {w.shape}")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(w))):
        raise IdentifyError("torque and rotor speed must be finite numbers")
    if np.any(w <= 0):
        raise IdentifyError(f"rotor speeds must be positive, got {w.tolist()}")
    if rotors < 1:
        raise IdentifyError(f"rotor count must be at least 1, got {rotors}")
    k = np.abs(q) / (rotors * w * w)                                   # (4.19), corrected
    return TorqueResult(float(k.mean()), float(k.std(ddof=1)) if len(k) > 1 else 0.0,
                        tuple(float(v) for v in k), rotors)


def read_torque_csv(path) -> tuple[np.ndarray, np.ndarray]:
    """``torque_n_m,omega_rad_s`` per line (header optional); errors name the line."""
    from pathlib import Path
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (FileNotFoundError, UnicodeDecodeError) as exc:
        raise IdentifyError(f"{path}: cannot read ({exc})") from None
    q, w = [], []
    for lineno, line in enumerate(lines, 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        cells = [c.strip() for c in line.split(",")]
        if lineno == 1 and not _is_number(cells[0]):
            continue
        if len(cells) != 2:
            raise IdentifyError(f"{path}: line {lineno}: expected 2 columns "
                                f"(torque_n_m,omega_rad_s), got {len(cells)}")
        try:
            a, b = float(cells[0]), float(cells[1])
        except ValueError:
            raise IdentifyError(f"{path}: line {lineno}: not a number: {line[:60]!r}") from None
        if not (math.isfinite(a) and math.isfinite(b)):
            raise IdentifyError(f"{path}: line {lineno}: not a finite number: {line[:60]!r}")
        q.append(a)
        w.append(b)
    if not q:
        raise IdentifyError(f"{path}: no measurements")
    return np.array(q), np.array(w)


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False
