"""Perceive: a frame and the telemetry about it -> one :class:`Percept`.

The edge of the loop that reads: the frame source, the vehicle client's
telemetry and the operator's queue.  What it makes of them is a frozen record
the rest of the step works from; nothing later reads the client again, so a
step's decision and control see one consistent instant.  The pure pieces
(:func:`flow_attitude`, :func:`sonar_height_m`, :func:`observation`) are also
what ``groundstation replay`` runs on recorded telemetry.
"""
from __future__ import annotations

import math
import queue
import time
from dataclasses import dataclass

import numpy as np

from flightmath.clock import StallInjector
from flightmath.quaternion import mul, to_euler

from .. import mission as ms
from ..link.telemetry import slerp
from .closing import ClosingSpeed

FLOW_ATTITUDE_PULL = 0.02   # a frame's pull toward the observer's attitude (~2 s at 25 Hz)


@dataclass(frozen=True)
class FlowAttitude:
    """The attitude handed to the flow pipeline at the last frame, and when."""
    q: np.ndarray
    t_vehicle_s: float


def flow_attitude(prev: FlowAttitude | None, dq, q_observer, t_frame: float) -> FlowAttitude:
    """The attitude handed to the flow pipeline at a frame.

    Frame to frame it moves by ``dq``, the rotation integrated from the
    reported body rates only (``AttitudeBuffer.rate_increment``; None when it
    cannot be had); it is pulled gently toward the observer's attitude so its
    tilt, which sets the plane normal, cannot drift.
    """
    if prev is None or dq is None:
        q = np.asarray(q_observer, dtype=float)
    else:
        q = slerp(mul(prev.q, dq), q_observer, FLOW_ATTITUDE_PULL)
    return FlowAttitude(q, t_frame)


def sonar_height_m(sonar) -> float:
    """The sonar's range (m) for gain scheduling; NaN when it has none.

    The range along the body axis, not the vertical height: at the tilts
    flown (<= 20 deg) the difference (<= 6%) does not matter to a gain."""
    if sonar is None or not sonar.min_distance <= sonar.current_distance <= sonar.max_distance:
        return math.nan
    return sonar.current_distance / 100.0


def feed_closing(closing: ClosingSpeed, sonar, est) -> None:
    """One step's sonar message (or None) and flow estimate (or None) into ``closing``."""
    valid = est is not None and est.valid
    closing.step(None if sonar is None else sonar.time_boot_ms * 1e-3, sonar_height_m(sonar),
                 est.t_s if valid else None, float(est.w_ned[2]) if valid else None)


def observation(now: float, est, vehicle_state, synced: bool, att, sonar,
                operator: ms.Operator | None, sonar_rate_m_s: float = math.nan) -> ms.Observation:
    """What the mission sees: ``att`` and ``sonar`` are ``(t_host_s, message)`` or None."""
    flow_valid = bool(est is not None and est.valid)
    st = vehicle_state
    return ms.Observation(
        t_s=now, connected=st is not None, armed=bool(st and st.armed),
        mode=st.mode_name if st else "", synced=synced,
        attitude_age_s=now - att[0] if att else math.inf,
        sonar_age_s=now - sonar[0] if sonar else math.inf,
        sonar_m=sonar[1].current_distance / 100.0 if sonar else math.nan,
        sonar_t_s=sonar[1].time_boot_ms * 1e-3 if sonar else None,
        sonar_rate_m_s=sonar_rate_m_s,
        flow_valid=flow_valid, w_z=float(est.w_ned[2]) if flow_valid else None, operator=operator)


@dataclass(frozen=True)
class Percept:
    """One step's view of the world."""
    now: float                    # host time on the client's clock
    frame: object | None          # groundstation.video.sources.Frame, or None (none in time)
    t_frame: float | None         # its capture time on the vehicle clock (when synced)
    est: object | None            # groundstation.flow.pipeline.FlowEstimate, or None
    obs: ms.Observation           # what the mission decides on
    yaw_now_rad: float | None     # the vehicle's heading now (a flow law holds it)
    sonar_h_m: float              # the sonar range for gain scheduling, NaN if none

    @property
    def flow_valid(self) -> bool:
        return self.obs.flow_valid

    @property
    def sonar_rate_m_s(self) -> float:
        """The range rate on what is below (:class:`.closing.ClosingSpeed`), NaN if not known."""
        return self.obs.sonar_rate_m_s


class Perceiver:
    """Reads one step's inputs.  ``frame_timeout_s``: real time, a frame late by
    this much is a step without one (the mission sees the flow missing);
    lockstep never decides by the wall clock (a frame always comes).
    ``telemetry_wait_s``: how long a frame may wait for the telemetry that
    covers its instant (it may still be on the radio); 0 in lockstep, where
    nothing arrives while the loop works."""

    def __init__(self, client, source, pipeline, lockstep: bool):
        self.client, self.source, self.pipeline = client, source, pipeline
        self.lockstep = lockstep
        self.frame_timeout_s = 120.0 if lockstep else 0.2
        self.telemetry_wait_s = 0.0 if lockstep else 0.08
        # The vehicle's attitude estimate lags the airframe by its gyro
        # filtering (MPU6000 DLPF group delay + the loop's sample averaging),
        # so the estimate that describes a frame is the one reported later.
        self.attitude_lag_s = 0.0   # could be compensated here (issue 5)
        self.flow_att: FlowAttitude | None = None
        self.operator: queue.SimpleQueue = queue.SimpleQueue()   # keyboard thread -> loop
        self._stall = StallInjector.from_env(salt=2)     # a test hook; nothing unless set
        # Wall seconds waiting for frames (the emulator's share in lockstep) and in the flow.
        self.timing_s = {"waiting_for_frames": 0.0, "flow": 0.0}
        self.closing = ClosingSpeed()

    def perceive(self) -> Percept | None:
        """The step's percept; None when a lockstep stream has ended (in lockstep
        a frame always comes: none means the emulator ended it, or hung for minutes)."""
        c = self.client
        self._stall.maybe_stall()
        t0 = time.perf_counter()
        frame = self.source.read(timeout_s=self.frame_timeout_s)
        self.timing_s["waiting_for_frames"] += time.perf_counter() - t0
        if frame is None and self.lockstep:
            return None
        now = c.now_s()
        est = t_frame = None
        if frame is not None and c.timesync_synced:
            # A frame stamped in vehicle time (SITL) is matched to telemetry in
            # that time directly; a capture card's frame goes through TIMESYNC.
            t_frame = (frame.t_vehicle_s if frame.t_vehicle_s is not None
                       else c.host_to_vehicle_s(frame.t_host_s))
            att = c.wait_attitude_at_vehicle_s(t_frame + self.attitude_lag_s, self.telemetry_wait_s)
            if att is not None:
                dq = None if self.flow_att is None else \
                    c.rate_increment_vehicle_s(self.flow_att.t_vehicle_s, t_frame)
                self.flow_att = flow_attitude(self.flow_att, dq, att[0], t_frame)
                t0 = time.perf_counter()
                est = self.pipeline.process(frame.image, t_frame, self.flow_att.q)
                self.timing_s["flow"] += time.perf_counter() - t0
        try:
            op = self.operator.get_nowait()    # one command a frame; none is ever lost
        except queue.Empty:
            op = None
        sonar = c.latest_with_time("DISTANCE_SENSOR")     # one read for the mission and the law
        feed_closing(self.closing, None if sonar is None else sonar[1], est)
        obs = observation(now, est, c.vehicle_state, c.timesync_synced,
                          c.latest_with_time("ATTITUDE_QUATERNION"), sonar, op,
                          self.closing.rate_m_s())
        att_now = c.attitude_at(now)
        return Percept(now=now, frame=frame, t_frame=t_frame, est=est, obs=obs,
                       yaw_now_rad=None if att_now is None else float(to_euler(att_now[0])[2]),
                       sonar_h_m=sonar_height_m(None if sonar is None else sonar[1]))
