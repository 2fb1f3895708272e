"""VehicleClient against a vehicle made of a real codec on the far end of a pseudo-terminal.

The peer answers COMMAND_LONG with COMMAND_ACK (or, when told, does not), answers
TIMESYNC with its own boot clock, streams HEARTBEAT and ATTITUDE_QUATERNION, and
serves a parameter list while deliberately dropping a seeded quarter of it.
"""
import collections
import os
import select
import subprocess
import sys
import threading
import time
import tty

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flightmath.mavlink_codec import key_from_passphrase, make_codec, mavlink, signing_timestamp
from groundstation.link import VehicleClient
from groundstation.link.tlog import read_tlog

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED


def truth_rotation(t_vehicle_s):
    """The peer's attitude as a function of its boot time: a slow tumble."""
    t = t_vehicle_s
    return Rotation.from_rotvec([0.3 * np.sin(2.0 * t), 0.2 * np.cos(1.5 * t), 0.5 * t])


class Peer(threading.Thread):
    def __init__(self, master_fd, *, seed=0, key=None, n_params=80, drop_fraction=0.25):
        super().__init__(daemon=True, name="test-vehicle")
        self.fd = master_fd
        ts = signing_timestamp(time.time()) if key is not None else 0
        self.codec = make_codec(1, 1, key, initial_timestamp=ts)
        rng = np.random.default_rng(seed)
        self.boot = time.monotonic() - 7.0              # booted 7 s before the test
        self.params = {f"FLOW_P{i:02d}": 0.5 * i for i in range(n_params)}
        self.names = list(self.params)
        self.drop_on_list = set(rng.choice(n_params, int(drop_fraction * n_params),
                                           replace=False).tolist())
        self.drop_first_read = set(sorted(self.drop_on_list)[:3])
        self.reads = collections.Counter()
        self.ignore_once, self.never = {}, set()
        self.commands, self.gcs_heartbeats, self.setpoints = [], [], []
        self.intervals, self.seqs = {}, []
        self.armed, self.custom_mode = False, 0
        self.stop_event = threading.Event()

    def vtime(self):
        return time.monotonic() - self.boot

    def send(self, msg):
        os.write(self.fd, bytes(msg.pack(self.codec)))
        self.codec.seq = (self.codec.seq + 1) % 256     # pack() alone leaves seq alone

    def run(self):
        next_hb = next_att = time.monotonic()
        while not self.stop_event.is_set():
            try:
                ready, _, _ = select.select([self.fd], [], [], 0.004)
                if ready:
                    for m in self.codec.parse_buffer(os.read(self.fd, 4096)) or []:
                        if m.get_type() != "BAD_DATA":
                            self.seqs.append(m.get_seq())
                            self.handle(m)
                now = time.monotonic()
                if now >= next_hb:
                    next_hb += 0.2
                    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                        mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                    self.send(mavlink.MAVLink_heartbeat_message(
                        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                        self.custom_mode, mavlink.MAV_STATE_STANDBY, 3))
                if now >= next_att:
                    next_att += 0.02
                    t_ms = int(self.vtime() * 1000)
                    x, y, z, w = truth_rotation(t_ms / 1000.0).as_quat()
                    self.send(mavlink.MAVLink_attitude_quaternion_message(
                        t_ms, w, x, y, z, 0.1, 0.2, 0.5))
            except OSError:            # the client closed its end
                return

    def param_value(self, index):
        name = self.names[index]
        return mavlink.MAVLink_param_value_message(
            name.encode(), self.params[name], mavlink.MAV_PARAM_TYPE_REAL32, len(self.names), index)

    def handle(self, m):
        kind = m.get_type()
        if kind == "HEARTBEAT" and m.type == mavlink.MAV_TYPE_GCS:
            self.gcs_heartbeats.append((time.monotonic(), m.autopilot, m.get_srcSystem()))
        elif kind == "COMMAND_LONG":
            self.commands.append((m.command, m.confirmation, m.param1, m.param2))
            if m.command in self.never:
                return
            if self.ignore_once.get(m.command, 0) > 0:
                self.ignore_once[m.command] -= 1
                return
            if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = m.param1 == 1
                self.send(mavlink.MAVLink_statustext_message(
                    mavlink.MAV_SEVERITY_INFO, b"Arming motors" if self.armed else b"Disarming"))
            elif m.command == mavlink.MAV_CMD_DO_SET_MODE:
                self.custom_mode = int(m.param2)
            elif m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.intervals[int(m.param1)] = int(m.param2)
            self.send(mavlink.MAVLink_command_ack_message(
                m.command, ACCEPTED, 0, 0, m.get_srcSystem(), m.get_srcComponent()))
        elif kind == "TIMESYNC" and m.tc1 == 0:
            self.send(mavlink.MAVLink_timesync_message(int(self.vtime() * 1e9), m.ts1))
        elif kind == "PARAM_REQUEST_LIST":
            for i in range(len(self.names)):
                if i not in self.drop_on_list:
                    self.send(self.param_value(i))
        elif kind == "PARAM_REQUEST_READ":
            self.reads[m.param_index] += 1
            if m.param_index in self.drop_first_read and self.reads[m.param_index] == 1:
                return
            self.send(self.param_value(m.param_index))
        elif kind == "PARAM_SET":
            value = min(m.param_value, 10.0)            # the vehicle clamps to its range
            self.params[m.param_id] = value
            self.send(mavlink.MAVLink_param_value_message(
                m.param_id.encode(), value, m.param_type, len(self.names), 65535))
        elif kind == "SET_ATTITUDE_TARGET":
            self.setpoints.append(m)


def new_pty():
    master, slave = os.openpty()
    tty.setraw(slave)
    return master, slave


def start(tmp_path=None, *, seed=0, peer_key=None, client_key=None, **client_kw):
    master, slave = new_pty()
    peer = Peer(master, seed=seed, key=peer_key)
    peer.start()
    client = VehicleClient(os.ttyname(slave) + ",57600", key=client_key,
                           tlog_path=None if tmp_path is None else tmp_path / "session.tlog",
                           **client_kw)
    os.close(slave)
    return peer, client


def stop(peer, client):
    client.close()
    peer.stop_event.set()
    peer.join(2.0)
    os.close(peer.fd)


def eventually(predicate, timeout_s=2.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("gs")
    t0 = time.monotonic()
    peer, client = start(tmp, seed=21)
    yield peer, client, tmp / "session.tlog", t0
    stop(peer, client)


def test_heartbeat_gives_the_arducopter_mode(session):
    peer, client, _, _ = session
    state = client.wait_heartbeat(2.0)
    assert state.mav_type == mavlink.MAV_TYPE_QUADROTOR
    assert state.mode_name == "STABILIZE" and not state.armed


def test_arm_is_acknowledged_and_the_heartbeat_follows(session):
    peer, client, _, _ = session
    assert client.arm() == ACCEPTED
    assert peer.commands[-1] == (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0, 0.0)
    assert any(text == "Arming motors" for _, _, text in client.statustexts())
    assert eventually(lambda: client.wait_heartbeat(1.0).armed)


def test_an_unanswered_command_is_retried_with_the_confirmation_incremented(session):
    peer, client, _, _ = session
    peer.ignore_once[mavlink.MAV_CMD_DO_SET_MODE] = 1
    assert client.set_mode("alt_hold", timeout_s=0.3) == ACCEPTED
    tries = [c for c in peer.commands if c[0] == mavlink.MAV_CMD_DO_SET_MODE]
    assert [c[1] for c in tries] == [0, 1]
    assert tries[-1][2:] == (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 2.0)   # ALT_HOLD = 2
    assert eventually(lambda: client.wait_heartbeat(1.0).mode_name == "ALT_HOLD")
    assert client.set_mode(9) == ACCEPTED                                    # LAND by number
    with pytest.raises(ValueError, match="unknown ArduCopter mode 'HOVERISH'.*ALT_HOLD"):
        client.set_mode("HOVERISH")


def test_a_command_never_acknowledged_times_out_naming_it(session):
    peer, client, _, _ = session
    peer.never.add(mavlink.MAV_CMD_PREFLIGHT_CALIBRATION)
    t = time.monotonic()
    with pytest.raises(TimeoutError, match=r"MAV_CMD_PREFLIGHT_CALIBRATION \(241\).*3 attempts"):
        client.command_long(mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, [1], timeout_s=0.15,
                            retries=2)
    assert 0.44 < time.monotonic() - t < 1.0
    tries = [c[1] for c in peer.commands if c[0] == mavlink.MAV_CMD_PREFLIGHT_CALIBRATION]
    assert tries == [0, 1, 2]


def test_fetch_params_completes_despite_dropped_values(session):
    peer, client, _, _ = session
    got = client.fetch_params(timeout_s=10.0)
    assert got == peer.params and list(got) == peer.names
    # exactly the dropped indices were asked for again, by index; the ones whose
    # first re-request was dropped too were asked for twice
    assert set(peer.reads) == peer.drop_on_list
    assert all(peer.reads[i] >= 2 for i in peer.drop_first_read)


def test_set_param_returns_what_the_vehicle_holds(session):
    peer, client, _, _ = session
    assert client.set_param("FLOW_P03", 4.25) == 4.25
    assert client.set_param("FLOW_P04", 99.0) == 10.0        # clamped by the vehicle
    assert peer.params["FLOW_P04"] == 10.0 and client.params["FLOW_P03"] == 4.25
    with pytest.raises(ValueError, match="1..16"):
        client.set_param("A_NAME_LONGER_THAN_16", 1.0)


def test_streams_are_requested_by_message_interval(session):
    peer, client, _, _ = session
    results = client.request_streams()
    assert set(results.values()) == {ACCEPTED}
    assert peer.intervals == {mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 20_000,
                              mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR: 50_000,
                              mavlink.MAVLINK_MSG_ID_SCALED_IMU: 100_000,
                              mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1_000_000,
                              mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 200_000}


def test_attitude_setpoints(session):
    peer, client, _, _ = session
    n = len(peer.setpoints)
    client.send_attitude_setpoint([2.0, 0.0, 0.0, 0.0], 0.55)
    client.send_attitude_setpoint([0.0, 0.0, 0.0, 1.0], 0.25, body_rates=(0.1, -0.2, 0.3))
    assert eventually(lambda: len(peer.setpoints) == n + 2)
    a, b = peer.setpoints[n:]
    assert a.type_mask == 0b111 and list(a.q) == [1.0, 0.0, 0.0, 0.0]
    assert a.thrust == pytest.approx(0.55) and a.target_system == 1
    assert b.type_mask == 0 and b.body_pitch_rate == pytest.approx(-0.2)
    assert b.time_boot_ms >= a.time_boot_ms
    with pytest.raises(ValueError, match="thrust"):
        client.send_attitude_setpoint([1, 0, 0, 0], 1.5)
    with pytest.raises(ValueError, match="quaternion"):
        client.send_attitude_setpoint([np.nan, 0, 0, 0], 0.5)


def test_timesync_aligns_telemetry_with_host_time(session):
    peer, client, _, _ = session
    assert eventually(lambda: client.timesync_synced)
    t = client.now_s()
    assert abs((client.host_to_vehicle_s(t) - t) - (-peer.boot)) < 2e-3
    t_query = client.now_s() - 0.05
    q, omega = client.attitude_at(t_query)
    truth = truth_rotation(t_query - peer.boot)
    x = np.concatenate([q[1:], q[:1]])
    assert (Rotation.from_quat(x) * truth.inv()).magnitude() < 3e-3
    np.testing.assert_allclose(omega, [0.1, 0.2, 0.5], rtol=1e-6)
    dq = client.attitude_increment(t_query - 0.04, t_query)
    ref = truth_rotation(t_query - 0.04 - peer.boot).inv() * truth
    assert (Rotation.from_quat(np.concatenate([dq[1:], dq[:1]])) * ref.inv()).magnitude() < 3e-3
    assert client.latest("attitude_quaternion").get_srcSystem() == 1
    assert client.latest("SYS_STATUS") is None


def test_link_report_on_a_clean_link(session):
    peer, client, _, _ = session
    r = client.link_report()
    assert r.lost == 0 and r.bad_data == 0 and r.received > 50
    assert r.rx_bytes_per_s > 1000 and r.budget_bytes_per_s == 5760.0
    assert r.rtt_median_s is not None and r.rtt_median_s < 0.05
    assert client.errors == 0
    # and what the client sends is numbered so the vehicle can count our losses
    seqs = np.array(peer.seqs)
    assert len(seqs) > 20 and np.all(np.diff(seqs) % 256 == 1)


def test_gcs_heartbeat_at_1_hz_then_close_and_the_tlog(session):
    peer, client, tlog, t0 = session
    time.sleep(max(0.0, t0 + 3.3 - time.monotonic()))
    beats = list(peer.gcs_heartbeats)
    intervals = np.diff([t for t, _, _ in beats])
    assert len(beats) >= 4
    assert np.all(np.abs(intervals - 1.0) < 0.06), intervals
    assert {(a, s) for _, a, s in beats} == {(mavlink.MAV_AUTOPILOT_INVALID, 255)}
    client.close()
    assert not any(t.name.startswith("mavlink-") and t.is_alive() for t in threading.enumerate())
    assert not client.transport.is_open
    parser = make_codec(0, 0)
    seen = collections.Counter()
    for _, packet in read_tlog(tlog):
        (m,) = parser.parse_buffer(packet)
        seen[(m.get_type(), m.get_srcSystem())] += 1
    assert seen[("HEARTBEAT", 255)] == len(beats) or seen[("HEARTBEAT", 255)] == len(beats) + 1
    assert seen[("HEARTBEAT", 1)] > 10 and seen[("COMMAND_ACK", 1)] == 8
    assert seen[("PARAM_VALUE", 1)] >= 80 and seen[("COMMAND_LONG", 255)] >= 10


def test_signed_link_and_a_wrong_key():
    key = key_from_passphrase("flowland")
    peer, client = start(peer_key=key, client_key=key, heartbeat_hz=0, timesync_hz=0)
    try:
        assert client.arm(timeout_s=0.5) == ACCEPTED
    finally:
        stop(peer, client)
    peer, client = start(peer_key=key, client_key=key_from_passphrase("other"),
                         heartbeat_hz=0, timesync_hz=0)
    try:
        with pytest.raises(TimeoutError, match="COMPONENT_ARM_DISARM"):
            client.arm(timeout_s=0.2, retries=0)
        assert client.link_report().bad_data > 0 and client.vehicle_state is None
    finally:
        stop(peer, client)


def test_bad_connection_string_is_a_value_error():
    with pytest.raises(ValueError, match="needs HOST:PORT"):
        VehicleClient("tcp:localhost")


def test_the_link_never_imports_the_simulator():
    code = ("import sys, groundstation.link, groundstation.link.client; "
            "bad = [m for m in sys.modules if m.startswith('firmware_sim')]; "
            "assert not bad, bad")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
