"""``--forward udp:HOST:PORT``: the vehicle's MAVLink to another ground station, alongside.

A safety observer watches the flight in the tools they know (MAVProxy:
``mavproxy.py --master udpin:HOST:PORT``; QGroundControl listens on UDP 14550 by default):
every packet the client receives from the vehicle is sent, byte for byte as it came, to
``HOST:PORT``; what that station sends back arrives on the same socket (it answers the
address our packets come from, as MAVProxy's ``udpin`` does).

Commands back are subject to checks: only the message types in :data:`ALLOWED` pass
(commands, mode changes, parameters, stream requests), each must be addressed to this
vehicle (or broadcast), and it goes out through the client's own codec -- this ground
station's system id, its signing key when signing is on -- to meet the vehicle's own
validation like every command of ours.  Refused, and counted by type: anything that would
fly the vehicle or stand in for this ground station (HEARTBEAT: the vehicle's GCS
failsafe must keep hearing *us*; TIMESYNC; SET_ATTITUDE_TARGET, RC_CHANNELS_OVERRIDE,
MANUAL_CONTROL; everything else not listed).
"""
from __future__ import annotations

import logging
import re
import socket
import threading

from flightmath.mavlink_codec import make_codec

log = logging.getLogger(__name__)

ALLOWED = frozenset({
    "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ",
    "PARAM_SET", "REQUEST_DATA_STREAM", "MISSION_REQUEST_LIST", "AUTOPILOT_VERSION_REQUEST",
})
_SPEC = re.compile(r"^udp:(?P<host>[^:]+):(?P<port>\d+)$")


def parse_forward(spec: str) -> tuple[str, int]:
    """``udp:HOST:PORT`` -> (host, port); ValueError saying what is expected."""
    m = _SPEC.match(str(spec).strip())
    if not m or not 0 < int(m["port"]) < 65536:
        raise ValueError(f"--forward: expected udp:HOST:PORT, got {spec!r}")
    return m["host"], int(m["port"])


class Forwarder:
    """Relays between ``client`` (a VehicleClient) and one UDP ground station."""

    def __init__(self, spec: str, client, *, allowed=ALLOWED):
        self.host, self.port = parse_forward(spec)
        self.client, self.allowed = client, frozenset(allowed)
        self.addr = (socket.gethostbyname(self.host), self.port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("0.0.0.0", 0))
        self.sock.settimeout(0.2)
        self._codec = make_codec(255, 0)           # parses what the peer sends; never signs
        self.counters = {"to_peer": 0, "from_peer": 0, "passed": 0, "refused": {},
                         "send_errors": 0}
        self._own = (client.system_id, client.component_id)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read_loop, name="mavlink-forward",
                                        daemon=True)
        client.add_listener(self._to_peer)
        self._thread.start()

    def _to_peer(self, msg, _t_host_s) -> None:
        """Reader thread: every packet from the vehicle side, as it came."""
        if (msg.get_srcSystem(), msg.get_srcComponent()) == self._own:
            return
        try:
            self.sock.sendto(bytes(msg.get_msgbuf()), self.addr)
            self.counters["to_peer"] += 1
        except OSError:
            self.counters["send_errors"] += 1     # nobody listening yet: UDP says so, once

    def _read_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65536)
            except (socket.timeout, OSError):
                continue
            for msg in self._codec.parse_buffer(data) or []:
                try:
                    self._from_peer(msg)
                except Exception:  # noqa: BLE001 - one bad packet must not end the relay
                    log.exception("forward: handling %s failed", msg.get_type())

    def check(self, msg) -> str | None:
        """Why ``msg`` from the other station may not go to the vehicle, or None."""
        kind = msg.get_type()
        if kind not in self.allowed:
            return kind
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.client.target_system):
            return f"{kind} for system {target}"
        return None

    def _from_peer(self, msg) -> None:
        if msg.get_type() == "BAD_DATA":
            return
        self.counters["from_peer"] += 1
        why = self.check(msg)
        if why is not None:
            refused = self.counters["refused"]
            refused[why] = refused.get(why, 0) + 1
            return
        self.client.send(msg)            # our codec: our system id, our signature
        self.counters["passed"] += 1

    def close(self) -> dict:
        self._stop.set()
        try:
            self.client.remove_listener(self._to_peer)
        except Exception:  # noqa: BLE001 - the client may be gone already
            pass
        self._thread.join(1.0)
        self.sock.close()
        return dict(self.counters)
