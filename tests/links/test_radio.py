"""The emulated XBee link, through real ptys and real pyserial on both slaves."""
from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
import serial

from flightmath.mavlink_codec import make_codec, mavlink
from flightmath.params import ConfigError, from_dict
from firmware_sim.links import RadioLink, RadioParams

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs ptys")


def payload(n: int, seed: int = 0) -> bytes:
    return np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()


def open_port(link: RadioLink, side: str, timeout: float = 0.2) -> serial.Serial:
    port = serial.Serial(link.vehicle_port if side == "vehicle" else link.ground_port,
                         baudrate=57600, timeout=timeout)
    deadline = time.monotonic() + 2.0
    while not link.is_open(side):  # the bridge notices a new reader within 20 ms
        assert time.monotonic() < deadline, f"bridge never saw the {side} port open"
        time.sleep(0.002)
    return port


class Reader(threading.Thread):
    """Reads a port until stopped; remembers the bytes, the time of the last one, any error."""

    def __init__(self, port: serial.Serial):
        super().__init__(daemon=True)
        self.port, self.data, self.error = port, bytearray(), None
        self.last_t = None
        self._stop_flag = threading.Event()
        self.start()

    def run(self):
        while not self._stop_flag.is_set():
            try:
                chunk = self.port.read(4096)
            except (serial.SerialException, OSError, TypeError) as exc:
                self.error = exc
                return
            if chunk:
                self.data += chunk
                self.last_t = time.monotonic()

    def wait_for(self, n: int, timeout: float) -> bytes:
        deadline = time.monotonic() + timeout
        while len(self.data) < n and time.monotonic() < deadline and self.is_alive():
            time.sleep(0.005)
        return bytes(self.data)

    def wait_idle(self, idle_s: float = 0.2, timeout: float = 10.0) -> bytes:
        deadline = time.monotonic() + timeout
        seen, since = -1, time.monotonic()
        while time.monotonic() < deadline:
            if len(self.data) != seen:
                seen, since = len(self.data), time.monotonic()
            elif time.monotonic() - since > idle_s:
                break
            time.sleep(0.01)
        return bytes(self.data)

    def stop(self):
        self._stop_flag.set()
        self.join(timeout=2)


@pytest.fixture
def make_link():
    made = []

    def make(seed=0, **kw):
        link = RadioLink(RadioParams(**kw), seed=seed)
        made.append(link)
        ports = {s: open_port(link, s) for s in ("vehicle", "ground")}
        made.extend(ports.values())
        return link, ports["vehicle"], ports["ground"]

    yield make
    for obj in reversed(made):
        obj.close()


def is_subsequence(sub: bytes, full: bytes) -> bool:
    it = iter(full)
    return all(b in it for b in sub)


def accounted(stats: dict) -> int:
    return stats["bytes_out"] + stats["queued"] + sum(v for k, v in stats.items()
                                                      if k.startswith("lost_"))


# -- parameters ------------------------------------------------------------------------

def test_params_load_strictly():
    p = from_dict({"baud": 115200, "loss_prob": 0.01, "dropout_windows_s": [1, 2.5]}, RadioParams)
    assert p.baud == 115200 and p.dropout_windows_s == (1.0, 2.5)
    with pytest.raises(ConfigError, match="bauds"):
        from_dict({"bauds": 9600}, RadioParams)
    with pytest.raises(ConfigError, match="baud"):
        from_dict({"baud": 600}, RadioParams)
    with pytest.raises(ConfigError, match="dropout_windows_s"):
        from_dict({"dropout_windows_s": [1.0]}, RadioParams)
    with pytest.raises(ConfigError, match="dropout_length_s"):
        from_dict({"dropout_period_s": 1.0, "dropout_length_s": 1.0}, RadioParams)


# -- clean link --------------------------------------------------------------------------

def test_byte_exact_both_ways(make_link):
    link, veh, gnd = make_link()
    up, down = payload(4000, 1), payload(4000, 2)
    r_gnd, r_veh = Reader(gnd), Reader(veh)
    veh.write(down)
    gnd.write(up)
    assert r_gnd.wait_for(len(down), 5) == down
    assert r_veh.wait_for(len(up), 5) == up
    r_gnd.stop(), r_veh.stop()
    for d in ("to_ground", "to_vehicle"):
        s = link.stats()[d]
        assert s["bytes_in"] == s["bytes_out"] == 4000
        assert accounted(s) == s["bytes_in"]
    # CR, LF, XON/XOFF, ^C, ^D and NUL pass untouched (raw mode)
    specials = bytes([0x0D, 0x0A, 0x11, 0x13, 0x03, 0x04, 0x00, 0x7F, 0xFE]) * 10
    veh.write(specials)
    assert gnd.read(len(specials)) == specials


@pytest.mark.parametrize("baud", [57600, 115200])
def test_baud_rate_is_enforced(make_link, baud):
    link, veh, gnd = make_link(baud=baud, buffer_bytes=32768)
    data = payload(20000, 3)
    reader = Reader(gnd)
    t0 = time.monotonic()
    veh.write(data)
    expected = len(data) * 10 / baud
    time.sleep(expected * 0.6)
    rate = link.throughput("to_ground", window_s=expected * 0.4)
    got = reader.wait_for(len(data), expected * 2)
    elapsed = reader.last_t - t0
    reader.stop()
    assert got == data
    # Bytes can never arrive early; arriving late is the reader thread being
    # scheduled late on a loaded machine, so allow slack only on that side.
    assert expected * 0.98 <= elapsed <= expected + 0.25
    assert rate == pytest.approx(baud / 10, rel=0.05)   # the bridge's own delivery log
    assert link.stats()["to_ground"]["lost_overflow"] == 0


def test_latency_single_byte(make_link):
    link, veh, gnd = make_link(latency_s=0.05)
    delays = []
    for i in range(5):
        t = time.monotonic()
        veh.write(bytes([i]))
        assert gnd.read(1) == bytes([i])
        delays.append(time.monotonic() - t)
        time.sleep(0.02)
    assert 0.05 <= float(np.median(delays)) < 0.05 + 0.005


# -- impairments -----------------------------------------------------------------------

def test_random_loss_is_binomial_and_seeded(make_link):
    n, p = 20000, 0.05
    data = payload(n, 4)
    results = []
    for _ in range(2):  # same seed, same fates
        link, veh, gnd = make_link(seed=7, baud=1_000_000, buffer_bytes=65536, loss_prob=p)
        reader = Reader(gnd)
        veh.write(data)
        got = reader.wait_idle()
        reader.stop()
        s = link.stats()["to_ground"]
        sd = (n * p * (1 - p)) ** 0.5
        assert abs(s["lost_random"] - n * p) < 5 * sd
        assert s["bytes_out"] + s["lost_random"] == n == s["bytes_in"]
        assert len(got) == s["bytes_out"] and is_subsequence(got, data)
        results.append((s["lost_random"], got))
    assert results[0] == results[1]


def test_bit_flips_are_single_bits_and_counted(make_link):
    n = 15000
    data = payload(n, 5)
    link, veh, gnd = make_link(seed=3, baud=1_000_000, buffer_bytes=65536, flip_prob=0.02)
    reader = Reader(gnd)
    veh.write(data)
    got = reader.wait_for(n, 5)
    reader.stop()
    assert len(got) == n
    diff = np.frombuffer(got, np.uint8) ^ np.frombuffer(data, np.uint8)
    changed = diff[diff != 0]
    s = link.stats()["to_ground"]
    assert len(changed) == s["flipped"] > 0.01 * n
    assert np.all(np.unpackbits(changed[:, None], axis=1).sum(axis=1) == 1)


@pytest.mark.parametrize("kw, dead", [
    (dict(dropout_windows_s=(0.6, 0.9, 1.3, 1.5)),
     lambda t: 0.6 <= t < 0.9 or 1.3 <= t < 1.5),
    (dict(dropout_period_s=0.5, dropout_length_s=0.2),
     lambda t: t % 0.5 >= 0.3),
])
def test_dropout_windows_lose_exactly_their_bytes(make_link, kw, dead):
    link, veh, gnd = make_link(**kw)
    edges = [0.6, 0.9, 1.3, 1.5] if "dropout_windows_s" in kw else [0.3, 0.5, 0.8, 1.0, 1.3, 1.5]
    reader = Reader(gnd)
    sent_ok, lost, k = bytearray(), 0, 0
    while link.elapsed() < 1.75:
        k += 1
        burst = payload(10, 100 + k)
        t = link.elapsed()
        if all(abs(t - e) > 0.015 and abs(t + 0.005 - e) > 0.015 for e in edges):
            veh.write(burst)
            if dead(t):
                lost += len(burst)
            else:
                sent_ok += burst
        time.sleep(0.02)
    got = reader.wait_idle()
    reader.stop()
    s = link.stats()["to_ground"]
    assert lost > 100 and len(sent_ok) > 100
    assert s["lost_dropout"] == lost
    assert got == bytes(sent_ok)


def test_overflow_drops_and_counts_the_excess(make_link):
    link, veh, gnd = make_link(buffer_bytes=512)
    data = payload(10000, 6)
    reader = Reader(gnd)
    t0 = time.monotonic()
    veh.write(data)
    t_write = time.monotonic() - t0
    got = reader.wait_idle()
    reader.stop()
    s = link.stats()["to_ground"]
    assert s["bytes_in"] == 10000 == s["bytes_out"] + s["lost_overflow"]
    assert 512 <= s["bytes_out"] <= 512 + 5760 * t_write + 10
    assert got[:256] == data[:256] and is_subsequence(got, data)


def test_sustained_overflow_delivers_the_link_rate(make_link):
    link, veh, gnd = make_link(buffer_bytes=1024)
    reader = Reader(gnd)
    chunk, sent = 1152, 0  # twice the byte rate, in 100 ms chunks
    t_first = time.monotonic()
    for i in range(10):
        veh.write(payload(chunk, 200 + i))
        sent += chunk
        t_last = time.monotonic()
        time.sleep(0.1)
    reader.wait_idle()
    reader.stop()
    s = link.stats()["to_ground"]
    assert s["bytes_in"] == sent == s["bytes_out"] + s["lost_overflow"]
    expected = 1024 + 5760 * (t_last - t_first)
    assert abs(s["bytes_out"] - expected) < 300


# -- unplug / replug ---------------------------------------------------------------------

def test_ground_unplug_and_replug_while_traffic_flows(make_link):
    link, veh, gnd = make_link()
    gnd_reader, veh_reader = Reader(gnd), Reader(veh)
    stop = threading.Event()
    veh_errors = []

    def vehicle_traffic():  # telemetry, ~2 kB/s
        i = 0
        while not stop.is_set():
            try:
                veh.write(payload(100, i))
            except serial.SerialException as exc:
                veh_errors.append(exc)
            i += 1
            time.sleep(0.05)

    traffic = threading.Thread(target=vehicle_traffic, daemon=True)
    traffic.start()
    try:
        assert len(gnd_reader.wait_for(500, 2)) >= 500
        gnd.write(b"before")
        assert veh_reader.wait_for(6, 1) == b"before"

        link.unplug_ground()
        gnd_reader.join(timeout=2)
        assert isinstance(gnd_reader.error, serial.SerialException)  # the reader saw it
        with pytest.raises(serial.SerialException):
            gnd.write(b"x")
        gnd.close()
        assert not os.path.exists(link.ground_port)
        with pytest.raises(serial.SerialException):
            serial.Serial(link.ground_port, 57600, timeout=0.1)
        time.sleep(0.3)
        lost = link.stats()["to_ground"]["lost_unplugged"]
        assert lost > 0

        link.replug_ground()
        gnd2 = open_port(link, "ground")
        gnd2_reader = Reader(gnd2)
        assert len(gnd2_reader.wait_for(500, 2)) >= 500  # ground receives again
        gnd2.write(b"after")
        assert veh_reader.wait_for(11, 1) == b"beforeafter"  # vehicle side unaffected
        gnd2_reader.stop()
        gnd2.close()
    finally:
        stop.set()
        traffic.join(timeout=2)
    veh_reader.stop()
    assert not veh_errors and link._thread.is_alive()
    s = link.stats()["to_ground"]
    assert accounted(s) == s["bytes_in"]


def test_ground_closing_and_reopening_its_port(make_link):
    """No unplug: the application closes the port; bytes for it are dropped, then resume."""
    link, veh, gnd = make_link()
    gnd.close()
    deadline = time.monotonic() + 1
    while link.is_open("ground"):
        assert time.monotonic() < deadline
        veh.write(b"?")
        time.sleep(0.01)
    before = link.stats()["to_ground"]["lost_unplugged"]
    veh.write(b"nobody hears this")
    time.sleep(0.1)
    assert link.stats()["to_ground"]["lost_unplugged"] >= before + 17
    gnd = open_port(link, "ground")
    veh.write(b"hello again")
    assert gnd.read(11) == b"hello again"  # nothing stale in front
    gnd.close()


# -- MAVLink through a lossy link -------------------------------------------------------

def test_heartbeats_survive_one_percent_loss(make_link):
    link, veh, gnd = make_link(seed=11, baud=115200, buffer_bytes=65536, loss_prob=0.01)
    sender, receiver = make_codec(1, 1), make_codec(255, 190)
    packets = [bytes(mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 81, i, 3, 3
    ).pack(sender)) for i in range(300)]
    reader = Reader(gnd)
    veh.write(b"".join(packets))
    got = reader.wait_idle()
    reader.stop()
    msgs = []
    for i in range(0, len(got), 64):  # arbitrary chunking, as serial reads come
        msgs += receiver.parse_buffer(got[i:i + 64]) or []
    good = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    # 21-byte packets: 0.99**21 = 81 % untouched; a lost byte can also swallow the
    # start of the next packet, so about two thirds parse intact.
    assert len(good) >= 0.6 * len(packets)
    assert all(m.custom_mode < 300 and m.type == mavlink.MAV_TYPE_QUADROTOR for m in good)
    assert len({m.custom_mode for m in good}) == len(good)  # no duplicates
    assert link.stats()["to_ground"]["lost_random"] > 0
