"""Act: carry out a step's :class:`~.control.Control` over the link.

Commands go out without waiting for their COMMAND_ACK (a 25 Hz loop cannot
stall a second on a lost packet): the keep-up repeats what the vehicle has
not done yet -- the telemetry streams until attitude and sonar flow (e.g.
after a vehicle reboot), the mode until its heartbeat shows it (sooner when its
COMMAND_ACK is overdue); in lockstep,
the client's heartbeat and TIMESYNC (it has no ticker thread there).
The order is fixed: the mission's commands, the keep-up, the flight actions
(a lockstep run is the same run only if the same bytes go out in the same order).
"""
from __future__ import annotations

import math

from flightmath.mavlink_codec import mavlink

from .. import mission as ms
from .control import Arm, Control, Disarm, SetMode, Setpoint, ThrottleOverride

MODE_RESEND_S = 0.5       # a mode the heartbeat does not show yet goes out again
MODE_ACK_WAIT_S = 0.2     # and sooner when no COMMAND_ACK answered it: the command was lost
DISARM_RESEND_S = 0.5     # at most one forced disarm this often
STREAMS_RESEND_S = 2.0    # stale attitude or sonar: ask for the streams again


class Actuator:
    def __init__(self, client, mission: ms.MissionParams, lockstep: bool):
        self.client, self.mission, self.lockstep = client, mission, lockstep
        self.want_mode: str | None = None
        self._mode_sent_s = -math.inf
        self._mode_acks = 0               # DO_SET_MODE acks seen when the mode last went out
        self._disarm_sent_s = -math.inf
        self._streams_sent_s = -math.inf
        self._handlers = {SetMode: self._set_mode, Arm: self._arm, Disarm: self._disarm,
                          Setpoint: self._setpoint, ThrottleOverride: self._override}

    def act(self, out: Control, obs: ms.Observation, now: float) -> None:
        self._run(out.commands, now)
        self.keep_up(now, obs)
        self._run(out.flight, now)

    def _run(self, actions, now: float) -> None:
        for action in actions:
            try:
                self._handlers[type(action)](action, now)
            except TimeoutError:
                pass   # the mission retries where it matters (arming); others show in the log

    def _set_mode(self, a: SetMode, now: float) -> None:
        self.want_mode = a.mode
        self._send_mode(now)

    def _send_mode(self, now: float) -> None:
        self._mode_acks = self.client.ack_count(mavlink.MAV_CMD_DO_SET_MODE)
        self.client.set_mode(self.want_mode, wait=False)
        self._mode_sent_s = now

    def _arm(self, a: Arm, now: float) -> None:
        self.client.arm(wait=False)

    def _disarm(self, a: Disarm, now: float) -> None:
        if now - self._disarm_sent_s >= DISARM_RESEND_S:
            self.client.disarm(force=True, wait=False)
            self._disarm_sent_s = now

    def _setpoint(self, a: Setpoint, now: float) -> None:
        self.client.send_attitude_setpoint(a.q, a.thrust_frac, t_ref_vehicle_s=a.t_ref_vehicle_s)

    def _override(self, a: ThrottleOverride, now: float) -> None:
        c = self.client
        c.send(mavlink.MAVLink_rc_channels_override_message(
            c.target_system, c.target_component, 0, 0, a.us, 0, 0, 0, 0, 0))

    def keep_up(self, now: float, obs: ms.Observation) -> None:
        c = self.client
        if self.lockstep:
            c.service()
        st = c.vehicle_state
        if st is None:
            return
        timeout = self.mission.telemetry_timeout_s
        stale = obs.attitude_age_s > timeout or obs.sonar_age_s > timeout
        if stale and now - self._streams_sent_s >= STREAMS_RESEND_S:
            c.request_streams(wait=False)
            self._streams_sent_s = now
        if self.want_mode is not None:
            if st.mode_name == self.want_mode and st.t_host_s >= self._mode_sent_s:
                self.want_mode = None   # done: never fight a safety pilot's mode switch later
                return
            # The flow law's setpoints are ignored until the vehicle is in the mode: a lost
            # command is sent again as soon as its ack is overdue (the radio's round trip is
            # ~0.1 s), not only when the 1 Hz heartbeat still shows the old mode.
            unanswered = c.ack_count(mavlink.MAV_CMD_DO_SET_MODE) == self._mode_acks
            waited = now - self._mode_sent_s
            if waited >= MODE_RESEND_S or (unanswered and waited >= MODE_ACK_WAIT_S):
                self._send_mode(now)
