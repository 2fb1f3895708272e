"""The ground station's VehicleClient against the real emulator process,
through the emulated XBee pair (pseudo-terminals, 57600 baud)."""
import subprocess
import sys
import time

import numpy as np
import pytest

from groundstation.link.client import VehicleClient
from groundstation.link.tlog import read_tlog
from flightmath.mavlink_codec import mavlink as M

pytestmark = pytest.mark.slow   # the emulator as a process, in real time


def test_client_flies_the_command_set(emulator, tmp_path):
    _, _, port = emulator("--seed", "11")
    tlog = tmp_path / "flight.tlog"
    with VehicleClient(f"{port},57600", tlog_path=tlog) as gcs:
        state = gcs.wait_heartbeat(timeout_s=5)
        assert state.mode_name == "STABILIZE" and not state.armed
        assert gcs.set_mode("GUIDED_NOGPS") == M.MAV_RESULT_ACCEPTED
        deadline = time.monotonic() + 3
        while gcs.vehicle_state.mode_name != "GUIDED_NOGPS" and time.monotonic() < deadline:
            time.sleep(0.05)
        assert gcs.vehicle_state.mode_name == "GUIDED_NOGPS"
        time.sleep(1.0)                                      # boot gyro calibration
        assert gcs.arm() == M.MAV_RESULT_ACCEPTED
        assert gcs.disarm() == M.MAV_RESULT_ACCEPTED
        results = gcs.request_streams()
        assert all(r == M.MAV_RESULT_ACCEPTED for r in results.values())
        time.sleep(2.0)
        # Attitude telemetry, mapped from vehicle boot time to host time by TIMESYNC.
        assert gcs.timesync_synced
        now = gcs.now_s()
        q, omega = gcs.attitude_at(now - 0.1)
        assert abs(np.linalg.norm(q) - 1) < 1e-9 and np.linalg.norm(omega) < 0.05
        t_rx, msg = gcs.latest_with_time("ATTITUDE_QUATERNION")
        one_way = gcs.host_to_vehicle_s(t_rx) - msg.time_boot_ms / 1000
        # Air time + scheduling: ~10 ms quiet; a core eaten by another process can
        # add a few 100 Hz ticks.  The point is the TIMESYNC mapping (off by 0, not by s).
        assert -0.05 < one_way < 0.3
        report = gcs.link_report()
        print(report.summary())
        assert report.lost == 0
    packets = read_tlog(tlog)
    assert len(packets) > 100
    out = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types",
                          "HEARTBEAT", str(tlog)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.count("HEARTBEAT") >= 3


def test_refused_arm_reports_why_and_rc_override_works(emulator):
    """The ground station pushes the throttle up with RC_CHANNELS_OVERRIDE; the
    vehicle (STABILIZE needs the throttle low to arm) refuses and says why."""
    _, _, port = emulator("--seed", "14")
    with VehicleClient(f"{port},57600") as gcs:
        gcs.wait_heartbeat(timeout_s=5)
        time.sleep(1.2)
        for _ in range(5):
            gcs.send(M.MAVLink_rc_channels_override_message(1, 1, 0, 0, 1700, 0, 0, 0, 0, 0))
            time.sleep(0.05)
        assert gcs.arm() == M.MAV_RESULT_DENIED
        assert gcs.latest("COMMAND_ACK").result_param2 == 6   # "throttle"
        deadline = time.monotonic() + 2
        while time.monotonic() < deadline:   # the STATUSTEXT follows the ACK
            texts = [text for _, _, text in gcs.statustexts()]
            if any(t.startswith("Arm:") for t in texts):
                break
            time.sleep(0.05)
        assert any(t.startswith("Arm: throttle not low") for t in texts), texts
        assert not gcs.vehicle_state.armed
        time.sleep(1.2)                       # the override expires: throttle back to the stick
        assert gcs.arm() == M.MAV_RESULT_ACCEPTED
        assert gcs.set_param("ARM_TILT_MAX", 12.5) == pytest.approx(12.5)


def test_client_fetches_params_over_a_lossy_link(emulator):
    from firmware_sim.firmware import param_table
    _, _, port = emulator("--seed", "12", "--byte-loss", "0.05")
    with VehicleClient(f"{port},57600") as gcs:
        gcs.wait_heartbeat(timeout_s=10)
        t0 = time.monotonic()
        params = gcs.fetch_params(timeout_s=60)
        print(f"{len(params)} parameters in {time.monotonic() - t0:.1f} s at 5% byte loss")
        assert list(params) == list(param_table.NAMES)
        assert params["ATT_ALPHA"] == pytest.approx(4.2)
        assert gcs.link_report().lost > 0            # loss was real and was counted


def test_client_survives_the_serial_port_vanishing(emulator, tmp_path):
    """The radio's USB serial port unplugged and replugged: the client reopens it."""
    from firmware_sim.links.radio import RadioLink
    from firmware_sim.pacing import open_uart
    # Here the bridge lives in the test, so the test can pull the plug; the
    # emulator runs on the far end through --serial.
    link = RadioLink()
    del open_uart
    try:
        emulator("--serial", f"{link.vehicle_port},57600")
        with VehicleClient(f"{link.ground_port},57600") as gcs:
            gcs.wait_heartbeat(timeout_s=5)
            link.unplug_ground()
            time.sleep(1.5)
            link.replug_ground()
            before = gcs.vehicle_state.t_host_s
            deadline = time.monotonic() + 6
            while gcs.vehicle_state.t_host_s == before and time.monotonic() < deadline:
                time.sleep(0.1)
            assert gcs.vehicle_state.t_host_s > before       # heartbeats flow again
            assert gcs.transport.counters.reopen_successes >= 1
            assert gcs.set_mode("ALT_HOLD") == M.MAV_RESULT_ACCEPTED
    finally:
        link.close()


def test_client_survives_garbage_and_resumes(emulator):
    """Random bytes and truncated packets on the wire crash neither side."""
    _, _, port = emulator("--seed", "13")
    rng = np.random.default_rng(5)
    with VehicleClient(f"{port},57600") as gcs:
        gcs.wait_heartbeat(timeout_s=5)
        hb = bytes(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(gcs._tx_codec))
        for _ in range(20):
            gcs.transport.write(rng.integers(0, 256, 200, dtype=np.uint8).tobytes())
            gcs.transport.write(hb[: rng.integers(1, len(hb))])
        time.sleep(0.5)
        assert gcs.set_mode("LAND") == M.MAV_RESULT_ACCEPTED
        assert gcs.errors == 0


def test_link_budget_headroom_measured_at_the_bridge(emulator):
    """The telemetry the flow pipeline needs down and 25 Hz setpoints up each
    use <= 70% of 57600 baud, counted by the radio bridge itself."""
    from firmware_sim.links.radio import RadioLink
    link = RadioLink()
    try:
        emulator("--serial", f"{link.vehicle_port},57600")
        with VehicleClient(f"{link.ground_port},57600") as gcs:
            gcs.wait_heartbeat(timeout_s=5)
            assert all(r == M.MAV_RESULT_ACCEPTED for r in gcs.request_streams().values())
            gcs.set_mode("GUIDED_NOGPS")
            time.sleep(1.0)
            before, t0 = link.stats(), time.monotonic()
            got = []
            gcs.add_listener(lambda m, t: got.append(m))
            k = 0
            while time.monotonic() - t0 < 5.0:
                gcs.send_attitude_setpoint([1.0, 0.0, 0.0, 0.0], 0.3)
                k += 1
                time.sleep(max(0.0, t0 + k * 0.04 - time.monotonic()))
            dt = time.monotonic() - t0
            after = link.stats()
        budget = 57600 / 10
        down = (after["to_ground"]["bytes_out"] - before["to_ground"]["bytes_out"]) / dt
        up = (after["to_vehicle"]["bytes_out"] - before["to_vehicle"]["bytes_out"]) / dt
        counted = [m.get_type() for m in got]

        def rate_hz(kind):     # in vehicle time: a loaded host may run the loop late, not lossy
            t = [m.time_boot_ms for m in got if m.get_type() == kind]
            return (len(t) - 1) / ((t[-1] - t[0]) / 1000.0)
        att_hz, sonar_hz = rate_hz("ATTITUDE_QUATERNION"), rate_hz("DISTANCE_SENSOR")
        print(f"at the bridge: down {down:.0f} B/s ({100 * down / budget:.0f}%), "
              f"up {up:.0f} B/s ({100 * up / budget:.0f}%); attitude {att_hz:.1f} Hz, "
              f"sonar {sonar_hz:.1f} Hz")
        assert att_hz >= 49.0 and sonar_hz >= 19.0      # every one arrived: none lost
        assert counted.count("HEARTBEAT") >= 4 and counted.count("SYS_STATUS") >= 4
        assert down <= 0.7 * budget and up <= 0.7 * budget
    finally:
        link.close()


def test_signed_session_and_truth_side_channel(emulator, tmp_path):
    import socket
    from flightmath.mavlink_codec import key_from_passphrase, make_codec
    keyfile = tmp_path / "key"
    key = key_from_passphrase("field day")
    keyfile.write_bytes(key)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(3.0)
    _, _, port = emulator("--seed", "15", "--key", str(keyfile), "--truth-udp", str(sock.getsockname()[1]))
    with VehicleClient(f"{port},57600", key=key) as gcs:
        gcs.wait_heartbeat(timeout_s=5)
        assert gcs.set_mode("ALT_HOLD") == M.MAV_RESULT_ACCEPTED
    with VehicleClient(f"{port},57600") as unsigned:   # no key: it hears, but is not obeyed
        unsigned.wait_heartbeat(timeout_s=5)
        with pytest.raises(TimeoutError):
            unsigned.set_mode("LAND", timeout_s=0.5, retries=1)
    codec = make_codec(255, 191)
    seen = {}
    for _ in range(20):
        for m in codec.parse_buffer(sock.recv(4096)) or []:
            seen[m.get_type() if m.get_type() != "DEBUG_VECT" else m.name] = m
    sock.close()
    assert {"SIM_STATE", "TRUTH_POS", "TRUTH_VEL", "TRUTH_DECK"} <= set(seen)
    assert seen["SIM_STATE"].get_srcComponent() == M.MAV_COMP_ID_USER1
    deck = seen["TRUTH_DECK"]
    assert deck.x == pytest.approx(0.30) and deck.z == pytest.approx(0.0, abs=0.01)


def test_groundstation_link_command(emulator):
    _, _, port = emulator("--seed", "16")
    out = subprocess.run([sys.executable, "-m", "groundstation.cli", "link", "--connect",
                          f"{port},57600", "--duration", "2.5", "--set", "ATT_ALPHA=4.0",
                          "--mode", "ALT_HOLD"], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0] == "vehicle: type 2, mode STABILIZE, disarmed"
    assert "param ATT_ALPHA = 4" in lines and "mode ALT_HOLD: result 0" in lines
    assert lines[-1].startswith("ALT_HOLD") and "loss 0.0%" in lines[-1]
    # On the deck the EZ0 reads its 6 in minimum (0.152 m) plus its ~1 in of echo noise, and
    # which reading the last line shows depends on the wall clock: 6-9 in, never a height.
    sonar = float(lines[-1].split("sonar")[1].split()[0])
    assert 0.15 <= sonar <= 0.23, lines[-1]
    bad = subprocess.run([sys.executable, "-m", "groundstation.cli", "link", "--connect",
                          "/dev/no-such-radio"], capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "/dev/no-such-radio" in bad.stderr
