"""The emulator as its own process, reached through the emulated XBee pair.

Everything here goes over real pseudo-terminals with pyserial, the radio
bridge enforcing 57600 baud, exactly as the ground station will reach it.
"""
import threading
import time

import pytest
import serial
from pymavlink import mavutil

from flightmath.mavlink_codec import make_codec, mavlink as M

pytestmark = pytest.mark.slow   # the emulator as a process, in real time


class Peer:
    """A minimal ground station: codec over pyserial, a reader thread."""

    def __init__(self, port: str):
        self.port = serial.Serial(port, 57600, timeout=0.05)
        self.codec = make_codec(255, 190)
        self.msgs = []
        self.lock = threading.Lock()
        self.stop = False
        self.bytes_sent = 0
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self):
        while not self.stop:
            try:
                data = self.port.read(4096)
            except serial.SerialException:
                time.sleep(0.05)
                continue
            for m in self.codec.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    m.t_rx = time.monotonic()
                    with self.lock:
                        self.msgs.append(m)

    def send(self, msg):
        data = bytes(msg.pack(self.codec))
        self.bytes_sent += len(data)
        self.port.write(data)

    def heartbeat(self):
        self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def wait(self, pred, timeout=5.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                hit = [m for m in self.msgs if pred(m)]
            if hit:
                return hit[-1]
            time.sleep(0.02)
        raise TimeoutError("no matching message")

    def of_type(self, kind):
        with self.lock:
            return [m for m in self.msgs if m.get_type() == kind]

    def command(self, cmd, *params, timeout=3.0):
        p = list(params) + [0] * (7 - len(params))
        t0 = time.monotonic()
        self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))
        return self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd
                         and m.t_rx > t0, timeout)

    def close(self):
        self.stop = True
        self.thread.join(1)
        self.port.close()


def test_heartbeat_both_ways_mode_change_and_arm_over_ptys(emulator):
    _, port, _ = emulator("--seed", "1")
    peer = Peer(port)
    try:
        hb = peer.wait(lambda m: m.get_type() == "HEARTBEAT")
        assert mavutil.mode_string_v10(hb) == "STABILIZE"
        peer.heartbeat()
        ack = peer.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 20)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        hb = peer.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == 20)
        assert mavutil.mode_string_v10(hb) == "GUIDED_NOGPS"
        time.sleep(1.2)   # gyro calibration at boot
        assert peer.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        peer.wait(lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert peer.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED
    finally:
        peer.close()


def test_refused_arm_reason_over_ptys(emulator):
    """STABILIZE needs the throttle low to arm: with the throttle overridden high
    the arm is refused, with the reason in the ACK and in a STATUSTEXT."""
    _, port, _ = emulator("--seed", "2")
    peer = Peer(port)
    try:
        peer.wait(lambda m: m.get_type() == "HEARTBEAT")     # the link is up
        time.sleep(1.2)                                      # boot gyro calibration
        for _ in range(3):
            peer.send(M.MAVLink_rc_channels_override_message(1, 1, 0, 0, 1700, 0, 0, 0, 0, 0))
            time.sleep(0.05)
        ack = peer.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == M.MAV_RESULT_DENIED and ack.result_param2 == 6
        text = peer.wait(lambda m: m.get_type() == "STATUSTEXT" and m.text.startswith("Arm:"))
        assert "throttle not low" in text.text
    finally:
        peer.close()


def _arm_guided(peer):
    peer.wait(lambda m: m.get_type() == "HEARTBEAT")
    peer.heartbeat()
    time.sleep(1.2)
    assert peer.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert peer.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 20).result == 0


def test_failsafes_over_ptys(emulator):
    """Setpoints stop -> level + ALT_HOLD after 0.2 s; heartbeats stop -> LAND after 5 s."""
    _, port, _ = emulator("--seed", "5")
    peer = Peer(port)
    try:
        _arm_guided(peer)
        for k in range(50):
            peer.send(M.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.2))
            if k % 25 == 0:
                peer.heartbeat()
            time.sleep(0.04)
        t_last_setpoint = time.monotonic()
        fs = peer.wait(lambda m: m.get_type() == "STATUSTEXT" and "setpoint timeout" in m.text)
        delay = fs.t_rx - t_last_setpoint
        print(f"setpoint failsafe {delay:.3f} s after the last setpoint")
        assert 0.2 <= delay <= 0.2 + 0.02 + 0.1   # + two ticks + link latency and scheduling
        hb = peer.wait(lambda m: m.get_type() == "HEARTBEAT" and m.t_rx > fs.t_rx)
        assert mavutil.mode_string_v10(hb) == "ALT_HOLD"
        peer.heartbeat()
        t_last_hb = time.monotonic()
        lost = peer.wait(lambda m: m.get_type() == "STATUSTEXT" and "ground station lost" in m.text,
                         timeout=8.0)
        delay = lost.t_rx - t_last_hb
        print(f"GCS failsafe {delay:.3f} s after the last heartbeat")
        assert delay == pytest.approx(5.0, abs=0.1)
        hb = peer.wait(lambda m: m.get_type() == "HEARTBEAT" and m.t_rx > lost.t_rx)
        assert mavutil.mode_string_v10(hb) == "LAND"
    finally:
        peer.close()


def test_bad_setpoints_rejected_over_ptys(emulator):
    _, port, _ = emulator("--seed", "6")
    peer = Peer(port)
    try:
        _arm_guided(peer)
        for q in ([float("nan"), 0, 0, 0], [1.0, 0.0, 0.0, 0.1]):
            peer.send(M.MAVLink_set_attitude_target_message(0, 1, 1, 7, q, 0, 0, 0, 0.3))
        text = peer.wait(lambda m: m.get_type() == "STATUSTEXT" and "SET_ATTITUDE_TARGET" in m.text)
        assert "rejected" in text.text
        time.sleep(0.5)
        assert len([m for m in peer.of_type("STATUSTEXT") if "SET_ATTITUDE_TARGET" in m.text]) == 1
    finally:
        peer.close()


def test_signing_over_ptys_and_the_key_stays_out_of_logs(emulator, tmp_path):
    from flightmath.mavlink_codec import key_from_passphrase, signing_timestamp
    keyfile = tmp_path / "key.txt"
    keyfile.write_text("correct horse battery staple\n")
    proc, port, _ = emulator("--seed", "7", "--key", str(keyfile))
    peer = Peer(port)
    peer.codec = make_codec(255, 190, key_from_passphrase("correct horse battery staple"),
                            initial_timestamp=signing_timestamp(time.time()))
    try:
        hb = peer.wait(lambda m: m.get_type() == "HEARTBEAT")
        assert hb._signed
        time.sleep(1.2)
        unsigned = make_codec(255, 190)
        t0 = time.monotonic()
        peer.port.write(bytes(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                             1, 0, 0, 0, 0, 0, 0).pack(unsigned)))
        time.sleep(0.5)
        assert not [m for m in peer.of_type("COMMAND_ACK") if m.t_rx > t0]   # refused silently
        signed = bytes(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                      1, 0, 0, 0, 0, 0, 0).pack(peer.codec))
        peer.port.write(signed)
        ack = peer.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.t_rx > t0)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        assert peer.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED
        t1 = time.monotonic()
        peer.port.write(signed)                                             # replay
        time.sleep(0.5)
        assert not [m for m in peer.of_type("COMMAND_ACK") if m.t_rx > t1]
        peer.wait(lambda m: m.get_type() == "HEARTBEAT" and m.t_rx > t1
                  and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    finally:
        peer.close()
    proc.stop(5.0)
    out, err = "\n".join(proc.stdout_tail), "\n".join(proc.stderr_tail)
    key = key_from_passphrase("correct horse battery staple")
    for secret in ("correct horse", key.hex(), repr(key)):
        assert secret not in out and secret not in err


def test_stock_tool_over_tcp(emulator):
    """pymavlink's own mavutil, as MAVProxy uses it, on the --tcp port."""
    em, _, _ = emulator("--seed", "8", "--tcp", "0")
    try:
        tcp = em.ports["tcp"]
        conn = mavutil.mavlink_connection(f"tcp:{tcp}", source_system=255, dialect="ardupilotmega")
        assert conn.wait_heartbeat(timeout=5) is not None
        assert conn.flightmode == "STABILIZE"
        conn.set_mode(20)
        for _ in range(30):
            conn.recv_match(type="HEARTBEAT", blocking=True, timeout=2)
            if conn.flightmode == "GUIDED_NOGPS":
                break
        assert conn.flightmode == "GUIDED_NOGPS"
    finally:
        conn.close()


def test_serial_option_runs_on_a_given_uart(emulator):
    """--serial DEV,BAUD: the emulator on a UART it is given (here a bare pty)."""
    import os
    import tty
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    try:
        _, link, _ = emulator("--serial", f"{path},57600")
        assert link == path
        codec = make_codec(255, 190)
        deadline, got = time.monotonic() + 5, []
        while time.monotonic() < deadline and not got:
            import select
            if select.select([master], [], [], 0.2)[0]:
                got = [m for m in codec.parse_buffer(os.read(master, 4096)) or []
                       if m.get_type() == "HEARTBEAT"]
        assert got and got[0].autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    finally:
        os.close(master)
        os.close(slave)
