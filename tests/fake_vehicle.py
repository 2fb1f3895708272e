"""A fake radio link and a scripted vehicle behind it, for in-process tests of the
ground station's flight loop with the real :class:`VehicleClient`.

Not a test module: test files import it.  The vehicle is a script, not a
simulation: heartbeat (mode, armed), attitude and sonar every frame from what
the test sets, TIMESYNC answers, and every message the ground station sent,
decoded with pymavlink's own parser (a codec we did not write) so tests can
assert on the bytes that went out.
"""
from __future__ import annotations

import queue
import threading

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as M

from groundstation.video.sources import Frame

MODE_NUMBER = {name: number for number, name in mavutil.mode_mapping_acm.items()}


class SteppedClock:
    """The lockstep host clock: it moves only when the test moves it."""

    def __init__(self, t0: float = 1000.0):
        self.t = t0

    def __call__(self) -> float:
        return self.t


class FakeLink:
    """A transport: what the vehicle side puts in ``rx`` the client reads; what the
    client writes is kept until the vehicle side takes it."""

    def __init__(self):
        self.rx: queue.SimpleQueue = queue.SimpleQueue()
        self.tx = bytearray()
        self.lock = threading.Lock()

    def read(self, n, timeout_s):
        try:
            return self.rx.get(timeout=timeout_s)
        except queue.Empty:
            return b""

    def write(self, buf):
        with self.lock:
            self.tx += buf

    def take_tx(self) -> bytes:
        with self.lock:
            out, self.tx = bytes(self.tx), bytearray()
        return out

    def close(self):
        pass


class ScriptedVehicle:
    """Vehicle time is host time + ``OFFSET_S``.  Each :meth:`frame` the vehicle
    reads what the ground station sent (obeying DO_SET_MODE and ARM_DISARM, as
    ArduCopter would), then sends a heartbeat, two attitude samples (20 ms apart,
    the newest at the frame's instant), a sonar reading of ``sonar_m`` and TIMESYNC
    answers.  ``received``: every ground-station message, in order."""

    OFFSET_S = 100.0

    def __init__(self, link: FakeLink, clock: SteppedClock, q=(1.0, 0.0, 0.0, 0.0)):
        self.link, self.clock = link, clock
        self.mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self.q = tuple(q)
        self.sonar_m = 0.15
        self.mode = "STABILIZE"
        self.armed = False
        self.received: list = []
        self._replies: list = []
        self.sent = 0
        self.ack_commands = False      # answer the commands it obeys with COMMAND_ACK
        self.lose_mode_commands = 0    # the next N DO_SET_MODE are lost on the radio

    def t_vehicle_s(self) -> float:
        return self.clock() + self.OFFSET_S

    def _obey(self, msg) -> None:
        if msg.get_type() != "COMMAND_LONG":
            return
        if msg.command == M.MAV_CMD_DO_SET_MODE:
            if self.lose_mode_commands > 0:
                self.lose_mode_commands -= 1
                return
            self.mode = mavutil.mode_mapping_acm[int(msg.param2)]
        elif msg.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 == 1.0
        else:
            return
        if self.ack_commands:
            self._replies.append(M.MAVLink_command_ack_message(msg.command, M.MAV_RESULT_ACCEPTED,
                                                               0, 0, msg.get_srcSystem(), 0))

    def take(self) -> list:
        """Read and obey what the ground station has sent so far; the TIMESYNC
        answers it calls for (sent with the next :meth:`frame`)."""
        for msg in self.parser.parse_buffer(self.link.take_tx()) or []:
            if msg.get_type() == "BAD_DATA":
                continue
            self.received.append(msg)
            self._obey(msg)
            if msg.get_type() == "TIMESYNC" and msg.tc1 == 0:
                self._replies.append(M.MAVLink_timesync_message(int(self.t_vehicle_s() * 1e9),
                                                                msg.ts1))
        return self.received

    def frame(self) -> bytes:
        out = bytearray()
        self.take()
        replies, self._replies = self._replies, []
        t_v = self.t_vehicle_s()
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        msgs = [M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                            base, MODE_NUMBER[self.mode], M.MAV_STATE_ACTIVE, 3)]
        msgs += [M.MAVLink_attitude_quaternion_message(int(round((t_v + dt) * 1e3)), *self.q,
                                                        0.0, 0.0, 0.0) for dt in (-0.02, 0.0)]
        msgs.append(M.MAVLink_distance_sensor_message(int(t_v * 1e3), 15, 645,
                                                      int(round(self.sonar_m * 100)), 0, 0, 25, 0))
        for m in msgs + replies:
            out += m.pack(self.mav)
        self.sent += len(out)
        self.link.rx.put(bytes(out))
        return bytes(out)

    def last(self, kind: str):
        """The newest message of a kind the ground station sent, or None."""
        for m in reversed(self.take()):
            if m.get_type() == kind:
                return m
        return None


class ScriptedSource:
    """A frame each read, stamped now on the host and 10 ms before the vehicle's
    newest attitude sample on the vehicle clock (ScriptedVehicle.OFFSET_S)."""

    def __init__(self, clock):
        self.clock, self.seq = clock, 0
        self.image = np.zeros((8, 8), np.uint8)

    def read(self, timeout_s=None):
        self.seq += 1
        t = self.clock()
        return Frame(self.image, t, self.seq, t + ScriptedVehicle.OFFSET_S - 0.01)
