"""Vehicle-side safety as ArduCopter does it: lean limit, crash check, estimator health.

Pure laws with their parameters; the firmware tick (:mod:`.loop`) composes them.
The two monitors (:func:`estimator_health`, :func:`crash_check`) keep their
filter and timer in a :class:`MonitorState` and return its successor.

Lean limit (ArduCopter ``ANGLE_MAX``).  A desired attitude ``q`` (body -> NED)
is split into swing and twist about the body z axis,

    q = q_swing (x) q_twist,   q_twist = normalise(w, 0, 0, z),

so ``q_twist`` is the heading part and ``q_swing`` turns the body z axis away
from the NED z axis about a horizontal axis; its angle ``2 acos(w_swing)`` is
the tilt (``acos R33``).  The limit scales the swing angle down to the limit
and keeps its axis and the heading: the vehicle leans the same way, less.

Crash check (ArduCopter ``crash_check``).  Armed, the attitude error between
desired and estimated attitude larger than ``crash_angle_err_deg`` while the
vehicle is not climbing, for ``crash_time_s`` in a row: the vehicle is on its
side or upside down and the motors can only make it worse, so disarm.

Estimator health.  The conditioned observer takes its tilt from the
accelerometer and only the heading from the compass, so a sustained
horizontal acceleration (a tilted thrust vector) drags its tilt toward what
the accelerometer sees, and nothing inside it notices.  The compass, seen in
full 3-D, does: at Thunder Bay's ~74 deg inclination the field is nearly
vertical and a tilt error turns it.  The innovation is the angle between the
calibrated compass reading and the reference field turned into the body by
the estimate, ``angle(m_b, R^T m_ref)``; low-pass filtered over
``est_filter_s``, above ``est_innov_max_deg`` the estimate is reported off.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from flightmath.params import spec

DISARM_FORCE_MAGIC = 21196   # MAV_CMD_COMPONENT_ARM_DISARM param2: disarm even in flight


@dataclass(frozen=True)
class SafetyParams:
    angle_max_deg: float = spec(30.0, ge=5.0, le=80.0, unit="deg",
                                doc="ANGLE_MAX: lean limit on every attitude source")
    crash_check: int = spec(1, ge=0, le=1, doc="FS_CRASH_CHECK: 1 disarms on a detected crash")
    crash_angle_err_deg: float = spec(30.0, ge=10.0, le=180.0, unit="deg",
                                      doc="attitude error beyond which the vehicle is out of control")
    crash_climb_min_m_s: float = spec(0.5, ge=0.0, le=5.0, unit="m/s",
                                      doc="climbing faster than this is not a crash")
    crash_time_s: float = spec(2.0, gt=0.0, le=10.0, unit="s")
    guided_tilt_max_deg: float = spec(30.0, ge=1.0, le=80.0, unit="deg",
                                      doc="GUIDED_NOGPS setpoint lean limit (at most angle_max_deg)")
    guided_thrust_min: float = spec(0.0, ge=0.0, le=1.0, doc="GUIDED_NOGPS thrust floor, of 4 b w_max^2")
    guided_thrust_max: float = spec(0.9, ge=0.0, le=1.0, doc="GUIDED_NOGPS thrust ceiling")
    est_innov_max_deg: float = spec(4.0, gt=0.0, le=90.0, unit="deg",
                                    doc="filtered compass innovation beyond which the estimate is off")
    est_filter_s: float = spec(0.3, gt=0.0, le=10.0, unit="s")

    def __post_init__(self):
        from flightmath.params import ConfigError
        if self.guided_tilt_max_deg > self.angle_max_deg:
            raise ConfigError("", "guided_tilt_max_deg", f"{self.guided_tilt_max_deg} exceeds "
                              f"angle_max_deg ({self.angle_max_deg}): every lean limit is within ANGLE_MAX")
        if self.guided_thrust_min >= self.guided_thrust_max:
            raise ConfigError("", "guided_thrust_min", f"{self.guided_thrust_min} is not below "
                              f"guided_thrust_max ({self.guided_thrust_max})")


def tilt_rad(q) -> float:
    """Angle between body z and NED z: ``acos R33`` with ``R33 = 1 - 2(x^2 + y^2)``."""
    w, x, y, z = q
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))


def limit_tilt(q, max_tilt_rad: float) -> np.ndarray:
    """``q`` with its swing about a horizontal axis cut to ``max_tilt_rad``, heading kept."""
    w, x, y, z = (float(v) for v in q)
    n = math.hypot(w, z)
    if n < 1e-9:                       # tilted by pi: heading undefined, take the swing whole
        tw, tz = 1.0, 0.0
    else:
        tw, tz = w / n, z / n
    # q_swing = q (x) conj(q_twist), q_twist = (tw, 0, 0, tz); its z part is zero.
    sw = w * tw + z * tz
    sx = x * tw - y * tz
    sy = y * tw + x * tz
    if sw < 0.0:                       # the short way round
        sw, sx, sy = -sw, -sx, -sy
    angle = 2.0 * math.atan2(math.hypot(sx, sy), sw)
    if angle <= max_tilt_rad:
        return np.array([w, x, y, z])
    s = math.hypot(sx, sy)
    half = 0.5 * max_tilt_rad
    sw, sx, sy = math.cos(half), math.sin(half) * sx / s, math.sin(half) * sy / s
    # q = q_swing (x) q_twist
    return np.array([sw * tw, sx * tw + sy * tz, sy * tw - sx * tz, sw * tz])


def attitude_error_rad(q_desired, q_estimate) -> float:
    """Rotation angle between two attitudes (either quaternion sign)."""
    d = abs(float(np.dot(q_desired, q_estimate)))
    return 2.0 * math.acos(min(1.0, d))


def compass_innovation_rad(rot_body_to_ned, mag_body, mag_ref_ned) -> float:
    """Angle between the compass reading and the reference field seen through the estimate."""
    pred = rot_body_to_ned.T @ np.asarray(mag_ref_ned, dtype=float)
    m = np.asarray(mag_body, dtype=float)
    # |v| as numpy's norm computes it, sqrt(v . v), without its per-call overhead.
    nm, npred = math.sqrt(float(m.dot(m))), math.sqrt(float(pred.dot(pred)))
    if nm < 1e-9 or npred < 1e-9 or not math.isfinite(nm):
        return 0.0        # no reading yet: nothing to compare (the compass health says so)
    return math.acos(max(-1.0, min(1.0, float(pred @ m) / (nm * npred))))


MAX_GYRO_BIAS_RAD_S = 0.5   # MEMS gyro offsets are ~0.01-0.1 rad/s; beyond this the estimate is off
EST_OK_AGAIN = 0.7          # hysteresis: back to OK below 70 % of the innovation limit


class MonitorState(NamedTuple):
    innovation_rad: float = 0.0     # low-passed compass innovation
    estimate_ok: bool = True        # the compass agrees with the attitude estimate
    crash_s: float = 0.0            # how long the crash condition has held


def estimator_health(est, mag_gauss, mag_new: bool, st: MonitorState, params: SafetyParams,
                     mag_ref_ned, filter_dt: float) -> tuple[MonitorState, str | None]:
    """Low-passed compass innovation against the estimate (module docstring) and the
    bias check; returns the new state and, when the verdict changes, what to say.
    ``filter_dt`` is the time between compass samples."""
    innov = st.innovation_rad
    if mag_new:
        e = compass_innovation_rad(est.rot, mag_gauss, mag_ref_ned)
        a = min(1.0, filter_dt / params.est_filter_s)
        innov += a * (e - innov)
    limit = math.radians(params.est_innov_max_deg)
    # An innovation hovering at the limit must not fill the link with alternating texts.
    ok = innov <= (limit if st.estimate_ok else EST_OK_AGAIN * limit)
    # A bias estimate beyond any real gyro's offset is a filter gone wrong.
    ok = ok and all(abs(b) < MAX_GYRO_BIAS_RAD_S for b in est.bias_rad_s)
    text = None
    if ok != st.estimate_ok:
        text = ("Estimator OK again" if ok else
                f"Estimator off: compass disagrees by {math.degrees(innov):.0f} deg")
    if ok == st.estimate_ok and innov == st.innovation_rad:
        return st, None
    return MonitorState(innov, ok, st.crash_s), text


def crash_check(q_desired, est, armed: bool, st: MonitorState, params: SafetyParams,
                dt: float) -> tuple[MonitorState, bool]:
    """Out of control (attitude error large) and not climbing for crash_time_s;
    returns the new state and whether to disarm now."""
    crashing = (params.crash_check and armed
                and attitude_error_rad(q_desired, est.q) > math.radians(params.crash_angle_err_deg)
                and est.height.climb_rate_m_s < params.crash_climb_min_m_s)
    held = st.crash_s + dt if crashing else 0.0
    crashed = held >= params.crash_time_s
    if crashed:
        held = 0.0
    if held == st.crash_s:
        return st, crashed
    return MonitorState(st.innovation_rad, st.estimate_ok, held), crashed
