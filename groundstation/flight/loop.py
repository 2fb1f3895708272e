"""The ground station's flight loop: perceive -> decide -> control -> act, once a frame.

One iteration per video frame (25 Hz), four parts, each in its own module:

1. perceive (``perceive.py``): the frame and its capture time, the attitude at
   that time from the telemetry buffer (TIMESYNC-mapped), the inertial average
   flow ``w`` (groundstation.flow), the sonar and the operator -> a Percept;
2. decide (``groundstation.mission.step``, pure): the mission state machine may
   change phase and gives commands (mode, arm, disarm, RC throttle, flow law);
3. control (``control.py``, pure): the commands become actions; in a flow phase
   with valid flow the climb, hover (4.29) or landing (4.30) law gives the
   thrust vector ``u``, turned into an attitude + thrust setpoint (4.31) with
   the heading held;
4. act (``act.py``): the actions go out over the link with the keep-up retries;
   the step is logged (FlightLog, the recorder, live telemetry).

All I/O goes through the :class:`~groundstation.link.client.VehicleClient` and
a frame source; the loop reads no other clock than the client's.
"""
from __future__ import annotations

import math

from flightmath.vehicle import Vehicle

from .. import mission as ms
from ..control.flow_control import FlowGains
from ..flow.pipeline import FlowPipeline
from .act import Actuator
from .control import FLOW_PHASES, Control, ControlContext, ControlState, control
from .log import FLIGHT_LOG_ROWS, FlightLog
from .perceive import Perceiver, Percept

__all__ = ["FLIGHT_LOG_ROWS", "FLOW_PHASES", "FlightLog", "FlightLoop"]


class FlightLoop:
    def __init__(self, client, source, pipeline: FlowPipeline, vehicle: Vehicle, gains: FlowGains,
                 mission: ms.MissionParams, max_tilt_deg: float = 20.0, lockstep: bool = False,
                 log_rows: int | None = FLIGHT_LOG_ROWS, telemetry=None):
        self.client, self.source, self.pipeline = client, source, pipeline
        self.vehicle, self.gains, self.params = vehicle, gains, mission
        self.max_tilt = math.radians(max_tilt_deg)
        self.lockstep = lockstep
        self.ctx = ControlContext(vehicle, gains, mission, self.max_tilt)
        self.perceiver = Perceiver(client, source, pipeline, lockstep)
        self.actuator = Actuator(client, mission, lockstep)
        self.state = ms.MissionState()       # decide's state
        self.control = ControlState()        # control's state
        self.log = FlightLog(log_rows)
        self.recorder = None        # groundstation.record.StepRows: a row a step (recorder.attach)
        self._frames_published = 0
        # Live telemetry (groundstation.telemetry.RerunTelemetry): drawn each step, and
        # attached to the loop's step rows and the client's messages from the start.
        self.telemetry = telemetry
        if telemetry is not None:
            telemetry.attach(self)

    # -- the operator (any thread) ------------------------------------------------------------
    def request(self, command: ms.Operator | str) -> None:
        """Queue an operator command (hold, land, abort, disarm) for the next
        frame, from any thread; an unknown word is a ValueError naming it."""
        try:
            self.perceiver.operator.put(ms.Operator(command))
        except ValueError:
            raise ValueError(f"unknown operator command {command!r}; one of "
                             f"{', '.join(o.value for o in ms.Operator)}") from None

    # -- what the recorder and the telemetry read ---------------------------------------------
    @property
    def attitude_lag_s(self) -> float:
        return self.perceiver.attitude_lag_s

    @property
    def law(self) -> ms.Law | None:
        return self.control.law

    @property
    def yaw_hold(self) -> float:
        return self.control.yaw_hold_rad

    @property
    def ctrl(self):
        return self.control.ctrl

    @property
    def odo(self):
        return self.control.odo

    @property
    def odo_h0(self) -> float:
        return self.control.odo_h0_m

    # -- one step -----------------------------------------------------------------------------
    def step(self) -> bool:
        """One frame's work; False when the mission is over."""
        p = self.perceiver.perceive()
        if p is None:
            return False                                                  # the stream ended
        self.state, commands = ms.step(self.state, p.obs, self.params)    # decide
        self.control, out = control(self.control, self.state.phase, commands, p, self.ctx)
        self.actuator.act(out, p.obs, p.now)                              # act
        self._log(p, out)
        return self.state.phase != ms.Phase.DONE

    def _log(self, p: Percept, out: Control) -> None:
        est = p.est
        row = {"t": p.now, "t_frame": None if est is None else est.t_s,
               "phase": self.state.phase.value, "flow_valid": p.flow_valid,
               "reason": None if est is None else est.reason,
               "latency_s": None if p.frame is None else p.now - p.frame.t_host_s}
        if out.sp is not None:
            row.update(w=out.w.tolist(), u=out.u.tolist(), thrust_n=out.sp.thrust_n,
                       h_ratio=self.control.odo.h_ratio, sonar_m=p.sonar_h_m,
                       sonar_rate_m_s=p.sonar_rate_m_s, bridged=out.bridged)
        self.log.add(row)
        if self.recorder is not None:
            self.recorder.step(self, p.frame, est, out.u, out.sp, row)
        if self.telemetry is not None:
            self._publish(p, out)

    def _publish(self, p: Percept, out: Control) -> None:
        """One frame's worth of live telemetry (Rerun), on the vehicle clock."""
        c, tel, est, sp = self.client, self.telemetry, p.est, out.sp
        t = est.t_s if est is not None else c.host_to_vehicle_s(c.now_s()) if c.timesync_synced else None
        if t is None:
            return
        tel.phase(t, self.state.phase.value)
        if p.frame is not None:
            tel.frame(t, p.frame.image, getattr(est, "points_px", None),
                      getattr(est, "next_points_px", None))
        if est is not None:
            tel.flow(t, est.w_ned, est.valid, est.n_inliers, est.residual_rms_px)
        if sp is not None:
            tel.setpoint(t, out.u, sp.q, sp.thrust_n)
        att = c.latest("ATTITUDE_QUATERNION")
        if att is not None:
            tel.attitude(t, (att.q1, att.q2, att.q3, att.q4))
        flow_h = flow_pos = None
        odo, h0 = self.control.odo, self.control.odo_h0_m
        if odo is not None and h0 == h0:
            flow_h = h0 * odo.h_ratio
            flow_pos = [*(h0 * odo.position_over_h0), -flow_h]
        tel.heights(t, sonar_m=p.sonar_h_m, flow_m=flow_h)
        tel.positions(t, est_ned=flow_pos)
        servo = c.latest("SERVO_OUTPUT_RAW")
        if servo is not None:
            tel.motors(t, (servo.servo1_raw, servo.servo2_raw, servo.servo3_raw, servo.servo4_raw))
        self._frames_published += 1
        if self._frames_published % 25 == 1:
            tel.link(t, c.link_report())
