"""The ground station's flight loop: frame -> flow -> control -> setpoint -> link.

One iteration per video frame (25 Hz):

1. the frame and its capture time; the attitude at that time from the
   telemetry buffer (TIMESYNC-mapped);
2. the inertial average flow ``w`` (groundstation.flow);
3. the mission state machine sees the vehicle's state, the sonar and the flow
   validity, and may change phase (commands: mode, arm, disarm, RC throttle);
4. in a flow phase with valid flow: the climb, hover (4.29) or landing (4.30) law
   gives the thrust vector ``u``, turned into an attitude + thrust setpoint
   (4.31) with the heading held, sent as SET_ATTITUDE_TARGET.

The RC throttle override the mission uses for take-off is refreshed every
loop (the vehicle drops an override after 1 s).  All I/O goes through the
:class:`~groundstation.link.client.VehicleClient` and a frame source; the
loop reads no other clock than the client's.
"""
from __future__ import annotations

import collections
import math
import queue
import time

import numpy as np

from flightmath.clock import StallInjector
from flightmath.mavlink_codec import mavlink
from flightmath.quaternion import from_euler, mul, to_euler
from flightmath.vehicle import GRAVITY_M_S2, Vehicle

from . import mission as ms
from .control import odometry
from .control.flow_control import FlowControlState, FlowGains, climb, hover, landing
from .control.thrust_vector import attitude_from_thrust_vector
from .flow.pipeline import FlowPipeline
from .link.telemetry import slerp


FLOW_PHASES = (ms.Phase.CLIMB, ms.Phase.HOVER, ms.Phase.LAND)


FLIGHT_LOG_ROWS = 1500   # rows a flight keeps by default: the last 60 s at 25 Hz


class FlightLog:
    """What happened at each frame: the last ``keep`` rows (a ring, so a flight
    of any length holds at most ``keep`` of them; ``keep=None`` keeps every row,
    for a bounded flight whose rows are compared, e.g. ``groundstation sitl``),
    and counts over the whole flight kept as it goes.  A row a step that must
    outlive the ring streams to disk (``groundstation.record``)."""

    def __init__(self, keep: int | None = FLIGHT_LOG_ROWS):
        if keep is not None and keep < 1:
            raise ValueError(f"keep must be at least 1 or None, got {keep}")
        self.keep = keep
        self.rows: collections.deque | list = [] if keep is None else collections.deque(maxlen=keep)
        self.phases: list = []
        self.steps = 0               # rows added since the start, kept or not
        self.frames = 0              # of them, steps with a frame
        self.flow_valid_frames = 0   # of them, steps with valid flow

    def add(self, row: dict) -> None:
        self.rows.append(row)
        self.steps += 1
        if row.get("latency_s") is not None:
            self.frames += 1
        if row.get("flow_valid"):
            self.flow_valid_frames += 1


class FlightLoop:
    def __init__(self, client, source, pipeline: FlowPipeline, vehicle: Vehicle, gains: FlowGains,
                 mission: ms.MissionParams, max_tilt_deg: float = 20.0, lockstep: bool = False,
                 log_rows: int | None = FLIGHT_LOG_ROWS):
        self.client, self.source, self.pipeline = client, source, pipeline
        self.vehicle, self.gains, self.params = vehicle, gains, mission
        self.max_tilt = math.radians(max_tilt_deg)
        self.state = ms.MissionState()
        self.law: str | None = None
        self.ctrl = FlowControlState(np.zeros(3))
        self.throttle_us: int | None = None
        self.yaw_hold = 0.0
        self.last_flow_t: float | None = None
        self.odo = None
        self.log = FlightLog(log_rows)
        self._operator: queue.SimpleQueue = queue.SimpleQueue()   # keyboard thread -> loop
        self._last_setpoint = None
        self._q_flow = None
        self._t_flow = None
        self.attitude_lag_s = 0.0   # the gyro filter delay could be compensated here (issue 5)
        self._sat = (False, False, False)
        # In lockstep nothing arrives while we wait (the simulation waits for
        # us), and the client has no ticker thread: the loop services it.
        self.lockstep = lockstep
        self.telemetry_wait_s = 0.0 if lockstep else 0.08
        # Real time: a frame late by 0.2 s is a step without one (the mission
        # sees the flow missing).  Lockstep: never decide by the wall clock.
        self.frame_timeout_s = 120.0 if lockstep else 0.2
        self._stall = StallInjector.from_env(salt=2)     # a test hook; nothing unless set
        self.want_mode: str | None = None
        self._mode_sent_s = -math.inf
        self._disarm_sent_s = -math.inf
        self._streams_sent_s = -math.inf
        self.odo_h0 = math.nan
        self._t_frame: float | None = None   # capture time (vehicle) of the frame in hand
        self.telemetry = None       # e.g. groundstation.telemetry.RerunTelemetry
        self.recorder = None        # e.g. groundstation.record.FlightRecorder: a row a step
        self._frames_published = 0

    @property
    def operator(self) -> None:
        return None

    @operator.setter
    def operator(self, command: str | None) -> None:
        """``loop.operator = "hold"|"land"|"abort"|"disarm"`` from any thread."""
        if command is not None:
            self._operator.put(command)

    def _observe(self, now: float, est) -> ms.Observation:
        flow_valid = bool(est is not None and est.valid)
        c = self.client
        st = c.vehicle_state
        att = c.latest_with_time("ATTITUDE_QUATERNION")
        sonar = c.latest_with_time("DISTANCE_SENSOR")
        try:
            op = self._operator.get_nowait()    # one command a frame; none is ever lost
        except queue.Empty:
            op = None
        return ms.Observation(
            t_s=now, connected=st is not None, armed=bool(st and st.armed),
            mode=st.mode_name if st else "", synced=c.timesync_synced,
            attitude_age_s=now - att[0] if att else math.inf,
            sonar_age_s=now - sonar[0] if sonar else math.inf,
            sonar_m=sonar[1].current_distance / 100.0 if sonar else math.nan,
            sonar_t_s=sonar[1].time_boot_ms * 1e-3 if sonar else None,
            flow_valid=flow_valid, w_z=float(est.w_ned[2]) if flow_valid else None, operator=op)

    def _execute(self, cmd: ms.Command, now: float) -> None:
        """Commands go out without waiting for their COMMAND_ACK (a 25 Hz loop
        cannot stall a second on a lost packet): :meth:`_keep_up` repeats
        them until the vehicle's heartbeat shows the effect."""
        c = self.client
        try:
            if cmd.kind == "mode":
                self.want_mode = cmd.value
                c.set_mode(cmd.value, wait=False)
                self._mode_sent_s = now
            elif cmd.kind == "arm":
                c.arm(wait=False)
            elif cmd.kind == "disarm":
                if now - self._disarm_sent_s >= 0.5:
                    c.disarm(force=True, wait=False)
                    self._disarm_sent_s = now
            elif cmd.kind == "spool_down":
                self._spool_down(now, cmd.value)
            elif cmd.kind == "throttle":
                self.throttle_us = int(cmd.value)
            elif cmd.kind == "flow":
                if self.law is None:       # x-y integral carries over climb -> hover -> land
                    self.ctrl = FlowControlState(np.zeros(3))
                self.law = cmd.value
                att = c.attitude_at(c.now_s())
                if att is not None:
                    self.yaw_hold = float(to_euler(att[0])[2])
        except TimeoutError:
            pass   # the mission retries where it matters (arming); others show in the log

    def _keep_up(self, now: float, obs: ms.Observation) -> None:
        """Repeat what the vehicle has not done yet: the telemetry streams
        until attitude and sonar flow (e.g. after a vehicle reboot), and the
        mode until its heartbeat shows it; in lockstep, heartbeat and TIMESYNC."""
        c = self.client
        if self.lockstep:
            c.service()
        st = c.vehicle_state
        if st is None:
            return
        timeout = self.params.telemetry_timeout_s
        stale = obs.attitude_age_s > timeout or obs.sonar_age_s > timeout
        if stale and now - self._streams_sent_s >= 2.0:
            c.request_streams(wait=False)
            self._streams_sent_s = now
        if self.want_mode is not None:
            if st.mode_name == self.want_mode and st.t_host_s >= self._mode_sent_s:
                self.want_mode = None   # done: never fight a safety pilot's mode switch later
            elif now - self._mode_sent_s >= 0.5:
                c.set_mode(self.want_mode, wait=False)
                self._mode_sent_s = now

    def _flow_attitude(self, t_frame: float, q_observer) -> np.ndarray:
        """The attitude handed to the flow pipeline at a frame.

        Frame to frame it moves by the rotation integrated from the reported
        body rates only (see ``AttitudeBuffer.rate_increment``); it is pulled
        gently toward the observer's attitude (2% a frame, ~2 s) so its tilt,
        which sets the plane normal, cannot drift.
        """
        dq = None
        if self._q_flow is not None and self._t_flow is not None:
            dq = self.client.rate_increment_vehicle_s(self._t_flow, t_frame)
        if dq is None:
            q = np.asarray(q_observer, dtype=float)
        else:
            q = slerp(mul(self._q_flow, dq), q_observer, 0.02)
        self._q_flow, self._t_flow = q, t_frame
        return q

    @staticmethod
    def _sonar_height_m(sonar) -> float:
        """The sonar's range (m) for gain scheduling; NaN when it has none.

        The range along the body axis, not the vertical height: at the tilts
        flown (<= 20 deg) the difference (<= 6%) does not matter to a gain."""
        if sonar is None or not sonar.min_distance <= sonar.current_distance <= sonar.max_distance:
            return math.nan
        return sonar.current_distance / 100.0

    def _spool_down(self, now: float, confirmed_s: float | None) -> None:
        """On the deck: level, heading held; thrust ``settle_thrust`` of the
        weight until the mission confirms the contact, then ramped over
        ``spool_down_s`` to ``spool_down_thrust``."""
        p = self.params
        weight = self.vehicle.mass_kg * GRAVITY_M_S2 / self.vehicle.max_collective_thrust_n
        a = 0.0 if confirmed_s is None else min(1.0, max(0.0, (now - confirmed_s) / p.spool_down_s))
        frac = p.settle_thrust + a * (p.spool_down_thrust - p.settle_thrust)
        self.client.send_attitude_setpoint(from_euler(0.0, 0.0, self.yaw_hold), frac * weight)

    def _send_override(self) -> None:
        if self.throttle_us is not None:
            self.client.send(mavlink.MAVLink_rc_channels_override_message(
                self.client.target_system, self.client.target_component, 0, 0, self.throttle_us,
                0, 0, 0, 0, 0))

    def step(self) -> bool:
        """One frame's work; False when the mission is over."""
        c = self.client
        self._stall.maybe_stall()
        frame = self.source.read(timeout_s=self.frame_timeout_s)
        if frame is None and self.lockstep:
            # In lockstep a frame always comes (the simulation waits for us):
            # none means the emulator ended the stream, or hung for minutes.
            return False
        now = c.now_s()
        est = None
        if frame is not None and c.timesync_synced:
            # A frame stamped in vehicle time (SITL) is matched to telemetry in
            # that time directly; a capture card's frame goes through TIMESYNC.
            # The vehicle's attitude estimate lags the airframe by its gyro
            # filtering (MPU6000 DLPF group delay + the loop's sample averaging),
            # so the estimate that describes the frame is the one reported later.
            lag = self.attitude_lag_s
            t_frame = (frame.t_vehicle_s if frame.t_vehicle_s is not None
                       else c.host_to_vehicle_s(frame.t_host_s))
            self._t_frame = t_frame
            att = c.attitude_at_vehicle_s(t_frame + lag)
            waited = 0.0
            while att is None and waited < self.telemetry_wait_s:
                time.sleep(0.01)   # telemetry for that instant may still be on the radio
                waited += 0.01
                att = c.attitude_at_vehicle_s(t_frame + lag)
            if att is not None:
                est = self.pipeline.process(frame.image, t_frame, self._flow_attitude(t_frame, att[0]))
        obs = self._observe(now, est)
        flow_valid = obs.flow_valid
        self.state, cmds = ms.step(self.state, obs, self.params)
        for cmd in cmds:
            self._execute(cmd, now)
        self._keep_up(now, obs)
        on_flow = self.state.phase in FLOW_PHASES and self.law is not None
        if not on_flow and self.state.phase not in (ms.Phase.HOLD,):
            self.law = None
        if not on_flow:
            self._send_override()
        row = {"t": now, "t_frame": None if est is None else est.t_s,
               "phase": self.state.phase.value, "flow_valid": flow_valid,
               "reason": None if est is None else est.reason,
               "latency_s": None if frame is None else now - frame.t_host_s}
        if on_flow and not flow_valid and self._last_setpoint is not None:
            c.send_attitude_setpoint(*self._last_setpoint)   # ride out a bad frame
        u = sp = None
        if on_flow and flow_valid:
            dt = 1.0 / 25.0 if self.last_flow_t is None else min(max(est.t_s - self.last_flow_t, 1e-3), 0.2)
            self.last_flow_t = est.t_s
            m = self.vehicle.mass_kg
            sonar = c.latest("DISTANCE_SENSOR")
            h = self._sonar_height_m(sonar)
            if self.law == "climb":
                u, self.ctrl = climb(self.ctrl, est.w_ned, dt, m, self.gains, self._sat, h,
                                     self.params.takeoff_height_m)
            else:
                law = landing if self.law == "land" else hover
                u, self.ctrl = law(self.ctrl, est.w_ned, dt, m, self.gains, self._sat, h)
            sp = attitude_from_thrust_vector(u, self.yaw_hold, self.max_tilt, 0.1 * m * GRAVITY_M_S2,
                                             0.9 * self.vehicle.max_collective_thrust_n)
            self._sat = sp.saturated_axes
            self._last_setpoint = (sp.q, sp.thrust_n / self.vehicle.max_collective_thrust_n)
            c.send_attitude_setpoint(*self._last_setpoint, t_ref_vehicle_s=self._t_frame)
            if self.odo is None:
                self.odo, self.odo_h0 = odometry.start(est.t_s, est.w_ned), h
            else:
                self.odo = odometry.update(self.odo, est.t_s, est.w_ned)
            row.update(w=est.w_ned.tolist(), u=u.tolist(), thrust_n=sp.thrust_n,
                       h_ratio=self.odo.h_ratio, sonar_m=h)
        self.log.add(row)
        if self.recorder is not None:
            self.recorder.step(self, frame, est, u, sp, row)
        if self.telemetry is not None:
            self._publish(frame, est, u, sp)
        return self.state.phase != ms.Phase.DONE

    def _publish(self, frame, est, u, sp) -> None:
        """One frame's worth of live telemetry (Rerun), on the vehicle clock."""
        c, tel = self.client, self.telemetry
        t = est.t_s if est is not None else c.host_to_vehicle_s(c.now_s()) if c.timesync_synced else None
        if t is None:
            return
        tel.phase(t, self.state.phase.value)
        if frame is not None:
            tel.frame(t, frame.image, getattr(est, "points_px", None),
                      getattr(est, "next_points_px", None))
        if est is not None:
            tel.flow(t, est.w_ned, est.valid, est.n_inliers, est.residual_rms_px)
        if sp is not None:
            tel.setpoint(t, u, sp.q, sp.thrust_n)
        att = c.latest("ATTITUDE_QUATERNION")
        if att is not None:
            tel.attitude(t, (att.q1, att.q2, att.q3, att.q4))
        sonar = self._sonar_height_m(c.latest("DISTANCE_SENSOR"))
        flow_h = flow_pos = None
        if self.odo is not None and self.odo_h0 == self.odo_h0:
            flow_h = self.odo_h0 * self.odo.h_ratio
            flow_pos = [*(self.odo_h0 * self.odo.position_over_h0), -flow_h]
        tel.heights(t, sonar_m=sonar, flow_m=flow_h)
        tel.positions(t, est_ned=flow_pos)
        servo = c.latest("SERVO_OUTPUT_RAW")
        if servo is not None:
            tel.motors(t, (servo.servo1_raw, servo.servo2_raw, servo.servo3_raw, servo.servo4_raw))
        self._frames_published += 1
        if self._frames_published % 25 == 1:
            tel.link(t, c.link_report())
