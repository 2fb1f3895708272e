"""The ground station's half of lockstep SITL (``firmware-sim --lockstep``).

In lockstep the simulation only advances when the ground station has
finished with a frame, so the ground station's clock is the simulation's:
:class:`SteppedClock` holds the sim time at which the current frame was
delivered, and is what the :class:`~groundstation.link.client.VehicleClient`
and the mission read as "now".  :class:`LockstepPeer` is what the SITL
video source calls: before a frame, wait until the link has read and
handled every byte the radio delivered before it (the frame header says how
many), then move the clock; when acknowledging the frame, report how many
bytes the ground station has written (the emulator takes exactly those).
See ``flightmath.video_wire`` for the protocol.
"""
from __future__ import annotations

import threading


class SteppedClock:
    """A clock that reads the latest frame's delivery time (sim seconds)."""

    def __init__(self, t0_s: float = 0.0):
        self._t = t0_s
        self._lock = threading.Lock()

    def __call__(self) -> float:
        with self._lock:
            return self._t

    def set(self, t_s: float) -> None:
        with self._lock:
            if t_s > self._t:
                self._t = t_s


class LockstepPeer:
    def __init__(self, client, clock: SteppedClock, timeout_s: float = 10.0):
        self.client, self.clock, self.timeout_s = client, clock, timeout_s

    def before_frame(self, radio_bytes: int, t_sent_s: float) -> None:
        self.client.wait_rx_bytes(radio_bytes, self.timeout_s)
        self.clock.set(t_sent_s)

    def tx_bytes(self) -> int:
        return self.client.tx_bytes
