"""The ground station's reader survives anything its transport, clock or handlers
throw, and the client says when the link is lost (issue 11, items 1 and 9)."""
import queue
import threading
import time

from flightmath.mavlink_codec import make_codec, mavlink as M
from groundstation.link import VehicleClient


class ScriptedTransport:
    """An in-memory transport: each read returns the next scripted item, raising
    it if it is an exception; nothing scripted reads as silence."""

    def __init__(self):
        self.items = queue.Queue()
        self.written = []

    def read(self, max_bytes, timeout_s):
        try:
            item = self.items.get(timeout=min(timeout_s, 0.01))
        except queue.Empty:
            return b""
        if isinstance(item, BaseException):
            raise item
        return item

    def write(self, data):
        self.written.append(bytes(data))

    def close(self):
        pass


class FakeClock:
    def __init__(self):
        self.t = 100.0
        self.lock = threading.Lock()

    def __call__(self):
        with self.lock:
            return self.t


def heartbeat(vehicle, mode=2, armed=True):
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return vehicle.encode(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR,
                                                      M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, mode, 4, 3))


def feed_and_wait(client, transport, *items):
    """Script the items and wait until the reader has handled their bytes
    (wait_rx_bytes: a count, its timeout only a guard against a hang)."""
    total = client._rx_done
    for item in items:
        transport.items.put(item)
        if isinstance(item, bytes):
            total += len(item)
    client.wait_rx_bytes(total, timeout_s=10.0)


def test_a_transport_that_raises_does_not_kill_the_reader():
    transport = ScriptedTransport()
    vehicle = make_codec(1, 1)
    with VehicleClient(transport=transport, ticker=False) as client:
        feed_and_wait(client, transport, OSError("USB adapter unplugged"), RuntimeError("driver bug"),
                      heartbeat(vehicle, mode=20))
        assert client._reader.is_alive()
        assert client.vehicle_state is not None and client.vehicle_state.custom_mode == 20
        assert client.errors >= 2


def test_a_handler_and_a_listener_that_raise_are_counted_and_the_reader_goes_on():
    transport = ScriptedTransport()
    vehicle = make_codec(1, 1)
    with VehicleClient(transport=transport, ticker=False) as client:
        def broken(msg, now):
            raise ValueError("handler bug")
        client._handlers["STATUSTEXT"] = broken
        client.add_listener(lambda msg, now: 1 / 0)
        feed_and_wait(client, transport,
                      vehicle.encode(M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, b"hello")),
                      heartbeat(vehicle, mode=9))
        assert client._reader.is_alive()
        assert client.vehicle_state.custom_mode == 9
        assert client.errors >= 3     # the handler once, the listener twice


def test_a_clock_that_raises_once_does_not_kill_the_reader():
    transport = ScriptedTransport()
    vehicle = make_codec(1, 1)
    calls = {"n": 0}
    base = time.monotonic

    def flaky():
        calls["n"] += 1
        if calls["n"] == 3:          # the reader's stamp of the first bytes
            raise OverflowError("clock source glitch")
        return base()
    with VehicleClient(transport=transport, ticker=False, clock=flaky) as client:
        feed_and_wait(client, transport, heartbeat(vehicle, mode=0), heartbeat(vehicle, mode=2))
        assert client._reader.is_alive()
        assert client.vehicle_state.custom_mode == 2


def test_link_lost_flags_the_stale_mode_and_armed_state():
    """Issue 11 item 9: after an unplug the last mode/armed stayed on show with
    no flag.  With the client's (simulated) clock 2 s past the last packet, it is."""
    transport = ScriptedTransport()
    clock = FakeClock()
    vehicle = make_codec(1, 1)
    with VehicleClient(transport=transport, ticker=False, clock=clock) as client:
        feed_and_wait(client, transport, heartbeat(vehicle, mode=20, armed=True))
        assert client.vehicle_state.armed and not client.link_lost
        with clock.lock:
            clock.t += 2.5
        report = client.link_report()
        assert client.link_lost and report.link_lost and report.silence_s >= 2.5
        assert client.vehicle_state.armed      # what it said last: stale, and flagged so
        feed_and_wait(client, transport, heartbeat(vehicle, mode=2, armed=True))
        assert not client.link_lost


def test_a_chunked_statustext_is_joined():
    """The vehicle sends a refusal's whole reason as MAVLink 2 chunks (id, chunk_seq)."""
    transport = ScriptedTransport()
    vehicle = make_codec(1, 1)
    text = "PARAM_SET RC1_MIN: rc.centre_us[0]: expected min_us < centre_us < max_us"
    chunks = [text[i:i + 50] for i in range(0, len(text), 50)]
    packets = [vehicle.encode(M.MAVLink_statustext_message(M.MAV_SEVERITY_WARNING, c.encode(), 7, i))
               for i, c in enumerate(chunks)]
    with VehicleClient(transport=transport, ticker=False) as client:
        feed_and_wait(client, transport, *packets,
                      vehicle.encode(M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, b"short", 0, 0)))
        assert [t for _, _, t in client.statustexts()] == [text, "short"]
