"""The ground station's flight loop: frame -> flow -> control -> setpoint -> link.

One iteration per video frame (25 Hz):

1. the frame and its capture time; the attitude at that time from the
   telemetry buffer (TIMESYNC-mapped);
2. the inertial average flow ``w`` (groundstation.flow);
3. the mission state machine sees the vehicle's state, the sonar and the flow
   validity, and may change phase (commands: mode, arm, disarm, RC throttle);
4. in a flow phase with valid flow: the hover (4.29) or landing (4.30) law
   gives the thrust vector ``u``, turned into an attitude + thrust setpoint
   (4.31) with the heading held, sent as SET_ATTITUDE_TARGET.

The RC throttle override the mission uses for take-off is refreshed every
loop (the vehicle drops an override after 1 s).  All I/O goes through the
:class:`~groundstation.link.client.VehicleClient` and a frame source; the
loop reads no other clock than the client's.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from flightmath.mavlink_codec import mavlink
from flightmath.quaternion import mul, to_euler
from flightmath.vehicle import Vehicle

from . import mission as ms
from .control import odometry
from .control.flow_control import (FlowControlState, FlowGains, hover, landing,
                                   scheduled_landing_gain)
from .control.thrust_vector import attitude_from_thrust_vector
from .flow.pipeline import FlowPipeline
from .link.telemetry import slerp


@dataclass
class FlightLog:
    rows: list = field(default_factory=list)      # per frame: dict of what happened
    phases: list = field(default_factory=list)


class FlightLoop:
    def __init__(self, client, source, pipeline: FlowPipeline, vehicle: Vehicle, gains: FlowGains,
                 mission: ms.MissionParams, max_tilt_deg: float = 20.0):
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
        self.log = FlightLog()
        self.operator: str | None = None   # set from another thread (keyboard)
        self._last_setpoint = None
        self._q_flow = None
        self._t_flow = None
        self.attitude_lag_s = 0.0   # the gyro filter delay could be compensated here (issue 5)
        self._sat = (False, False, False)

    def _observe(self, now: float, flow_valid: bool) -> ms.Observation:
        c = self.client
        st = c.vehicle_state
        att = c.latest_with_time("ATTITUDE_QUATERNION")
        sonar = c.latest_with_time("DISTANCE_SENSOR")
        op, self.operator = self.operator, None
        return ms.Observation(
            t_s=now, connected=st is not None, armed=bool(st and st.armed),
            mode=st.mode_name if st else "", synced=c.timesync_synced,
            attitude_age_s=now - att[0] if att else math.inf,
            sonar_age_s=now - sonar[0] if sonar else math.inf,
            sonar_m=sonar[1].current_distance / 100.0 if sonar else math.nan,
            flow_valid=flow_valid, operator=op)

    def _execute(self, cmd: ms.Command) -> None:
        c = self.client
        try:
            if cmd.kind == "mode":
                c.set_mode(cmd.value)
            elif cmd.kind == "arm":
                c.arm()
            elif cmd.kind == "disarm":
                c.disarm(force=True)
            elif cmd.kind == "throttle":
                self.throttle_us = int(cmd.value)
            elif cmd.kind == "flow":
                self.law = cmd.value
                self.ctrl = FlowControlState(np.zeros(3))
                att = c.attitude_at(c.now_s())
                if att is not None:
                    self.yaw_hold = float(to_euler(att[0])[2])
        except TimeoutError:
            pass   # the mission retries where it matters (arming); others show in the log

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

    def _send_override(self) -> None:
        if self.throttle_us is not None:
            self.client.send(mavlink.MAVLink_rc_channels_override_message(
                self.client.target_system, self.client.target_component, 0, 0, self.throttle_us,
                0, 0, 0, 0, 0))

    def step(self) -> bool:
        """One frame's work; False when the mission is over."""
        c = self.client
        frame = self.source.read(timeout_s=0.2)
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
            att = None
            for _ in range(8):   # telemetry for that instant may still be on the radio
                att = c.attitude_at_vehicle_s(t_frame + lag)
                if att is not None:
                    break
                time.sleep(0.01)
            if att is not None:
                est = self.pipeline.process(frame.image, t_frame, self._flow_attitude(t_frame, att[0]))
        flow_valid = bool(est is not None and est.valid)
        self.state, cmds = ms.step(self.state, self._observe(now, flow_valid), self.params)
        for cmd in cmds:
            self._execute(cmd)
        on_flow = self.state.phase in (ms.Phase.HOVER, ms.Phase.LAND) and self.law is not None
        if not on_flow:
            self._send_override()
        row = {"t": now, "phase": self.state.phase.value, "flow_valid": flow_valid,
               "reason": None if est is None else est.reason,
               "latency_s": None if frame is None else now - frame.t_host_s}
        if on_flow and not flow_valid and self._last_setpoint is not None:
            c.send_attitude_setpoint(*self._last_setpoint)   # ride out a bad frame
        if on_flow and flow_valid:
            dt = 1.0 / 25.0 if self.last_flow_t is None else min(max(est.t_s - self.last_flow_t, 1e-3), 0.2)
            self.last_flow_t = est.t_s
            m = self.vehicle.mass_kg
            if self.law == "land":
                sonar = c.latest("DISTANCE_SENSOR")
                h = sonar.current_distance / 100.0 if sonar is not None else math.nan
                k = scheduled_landing_gain(self.gains, h)
                u, self.ctrl = landing(self.ctrl, est.w_ned, dt, m, self.gains, self._sat, k_1_s=k)
            else:
                u, self.ctrl = hover(self.ctrl, est.w_ned, dt, m, self.gains, self._sat)
            sp = attitude_from_thrust_vector(u, self.yaw_hold, self.max_tilt, 0.1 * m * 9.81,
                                             0.9 * self.vehicle.max_collective_thrust_n)
            self._sat = sp.saturated_axes
            self._last_setpoint = (sp.q, sp.thrust_n / self.vehicle.max_collective_thrust_n)
            c.send_attitude_setpoint(*self._last_setpoint)
            self.odo = odometry.start(est.t_s, est.w_ned) if self.odo is None else \
                odometry.update(self.odo, est.t_s, est.w_ned)
            row.update(w=est.w_ned.tolist(), u=u.tolist(), thrust_n=sp.thrust_n,
                       h_ratio=self.odo.h_ratio)
        self.log.rows.append(row)
        return self.state.phase != ms.Phase.DONE
