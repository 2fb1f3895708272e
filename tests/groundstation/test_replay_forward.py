"""``--forward udp:HOST:PORT``: another ground station alongside (issue 14).

The checks on what comes back, on messages built here; then, when MAVProxy is installed,
a lockstep SITL flight forwarded to a real ``mavproxy.py --master udpin:...``: MAVProxy's
own tlog (read with pymavlink's stock reader) holds the vehicle's mode (GUIDED_NOGPS in
its heartbeats), its attitude and its status texts, and the parameters it asked for came
back (its PARAM_REQUEST_LIST went through the checks to the vehicle).
"""
from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from flightmath.mavlink_codec import make_codec, mavlink
from groundstation.forward import Forwarder, parse_forward

SCENARIOS = Path(__file__).resolve().parents[2] / "configs" / "scenarios"


class _Client:
    system_id, component_id, target_system = 255, 190, 1

    def __init__(self):
        self.sent, self.listeners = [], []

    def add_listener(self, cb):
        self.listeners.append(cb)

    def remove_listener(self, cb):
        self.listeners.remove(cb)

    def send(self, msg):
        self.sent.append(msg)


def _packet(msg, sysid=255, compid=190) -> bytes:
    return make_codec(sysid, compid).encode(msg)


def test_parse_forward():
    assert parse_forward("udp:127.0.0.1:14550") == ("127.0.0.1", 14550)
    for bad in ("tcp:h:1", "udp:h", "udp:h:0", "udp:h:99999", "h:1"):
        with pytest.raises(ValueError, match="expected udp:HOST:PORT"):
            parse_forward(bad)


def test_both_ways_and_the_checks():
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(5.0)
    client = _Client()
    fwd = Forwarder(f"udp:127.0.0.1:{peer.getsockname()[1]}", client)
    try:
        # vehicle -> peer, byte for byte; our own packets are not echoed
        vehicle_hb = mavlink.MAVLink_heartbeat_message(2, 3, 81, 20, 4, 3)
        raw = _packet(vehicle_hb, 1, 1)
        msg = make_codec(255, 0).parse_buffer(raw)[0]
        client.listeners[0](msg, 0.0)
        own = make_codec(255, 0).parse_buffer(_packet(vehicle_hb))[0]
        client.listeners[0](own, 0.0)
        data, addr = peer.recvfrom(4096)
        assert data == raw and fwd.counters["to_peer"] == 1
        # peer -> vehicle: allowed commands pass, the rest are refused by type
        for m in (mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
                  mavlink.MAVLink_param_request_list_message(1, 1),
                  mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
                  mavlink.MAVLink_command_long_message(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
                  mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1, 0, 0, 0],
                                                              0, 0, 0, 0.9),
                  mavlink.MAVLink_rc_channels_override_message(1, 1, *[1500] * 8)):
            peer.sendto(_packet(m), addr)
        deadline = time.monotonic() + 10     # only so a broken relay cannot hang the test
        while fwd.counters["from_peer"] < 6 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [m.get_type() for m in client.sent] == ["PARAM_REQUEST_LIST", "COMMAND_LONG"]
        assert client.sent[1].target_system == 1
        assert fwd.counters["refused"] == {"HEARTBEAT": 1, "COMMAND_LONG for system 7": 1,
                                           "SET_ATTITUDE_TARGET": 1, "RC_CHANNELS_OVERRIDE": 1}
    finally:
        fwd.close()
        peer.close()


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class _MavutilWatcher:
    """pymavlink's stock ``mavutil`` on ``udpin:`` (what MAVProxy is built on), on a thread:
    keeps what a safety observer would see and asks once for the parameters."""

    def __init__(self, port: int):
        import threading
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=254,
                                               dialect="ardupilotmega")
        self.msgs: list = []
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        asked, beat = False, 0.0
        while not self._stop:
            if time.monotonic() - beat > 0.5:    # a ground station says it is there
                self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                             0, 0, 0)
                beat = time.monotonic()
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is None:
                continue
            self.msgs.append(m)
            if not asked and m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1:
                self.conn.mav.param_request_list_send(1, 1)
                asked = True

    def close(self):
        self._stop = True
        self._thread.join(5)
        self.conn.close()


@pytest.mark.slow
def test_mavproxy_watches_a_forwarded_flight(tmp_path):
    """With MAVProxy installed, MAVProxy itself; without it, pymavlink's mavutil (the
    library MAVProxy is built on) as the stock client -- the test never skips."""
    exe = shutil.which("mavproxy.py") or str(Path(sys.executable).with_name("mavproxy.py"))
    from groundstation import sitl
    port = _free_udp_port()
    if not Path(exe).exists():
        # pip install --no-deps MAVProxy pynmeagps defusedxml: its declared deps would put
        # opencv-python over opencv-python-headless (same cv2 folder) and pull in vtk
        watcher = _MavutilWatcher(port)
        try:
            summary = sitl.run(SCENARIOS / "hover_static", seed=2, lockstep=True, max_time_s=12.0,
                               forward=f"udp:127.0.0.1:{port}")
        finally:
            watcher.close()
        _check_watched(summary["forward"], watcher.msgs)
        return
    mp = subprocess.Popen([sys.executable, exe, f"--master=udpin:127.0.0.1:{port}", "--daemon",
                           f"--logfile={tmp_path / 'mav.tlog'}", f"--state-basedir={tmp_path}",
                           "--default-modules=param"],
                          cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                          stdin=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60         # MAVProxy's start, not the flight's
        while not (tmp_path / "mav.tlog").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        summary = sitl.run(SCENARIOS / "hover_static", seed=2, lockstep=True, max_time_s=12.0,
                           forward=f"udp:127.0.0.1:{port}")
    finally:
        os.kill(mp.pid, signal.SIGTERM)
        try:
            mp.wait(20)
        except subprocess.TimeoutExpired:
            os.kill(mp.pid, signal.SIGKILL)
            mp.wait(5)
    log = mavutil.mavlink_connection(str(tmp_path / "mav.tlog"))
    msgs = []
    while (m := log.recv_match()) is not None:
        msgs.append(m)
    _check_watched(summary["forward"], msgs)


def _check_watched(fw: dict, msgs: list) -> None:
    assert fw["to_peer"] > 500 and fw["refused"].get("HEARTBEAT", 0) >= 1
    seen = {"modes": set(), "attitude": 0, "texts": [], "params": 0}
    for m in msgs:
        kind = m.get_type()
        if kind == "HEARTBEAT" and m.get_srcSystem() == 1:
            seen["modes"].add(mavutil.mode_mapping_acm.get(m.custom_mode))
        elif kind in ("ATTITUDE_QUATERNION", "ATTITUDE"):
            seen["attitude"] += 1
        elif kind == "STATUSTEXT":
            seen["texts"].append(m.text)
        elif kind == "PARAM_VALUE":
            seen["params"] += 1
    assert "GUIDED_NOGPS" in seen["modes"] and "ALT_HOLD" in seen["modes"], seen["modes"]
    assert seen["attitude"] > 200
    assert "Arming motors" in seen["texts"]
    assert fw["passed"] >= 1 and seen["params"] > 10     # its request went to the vehicle
