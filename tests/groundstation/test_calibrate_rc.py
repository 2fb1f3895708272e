"""RC transmitter calibration (thesis 3.2.1) against the transmitter's own end points.

In SITL the transmitter is the world's PPM receiver model, whose per-channel
min/centre/max (with +-1 us jitter) come from configs/sensors.toml: that is the
truth the calibration must find.  Then the firmware, flying the written
config, must command exactly +-20 deg at full roll and pitch stick.
"""
import math
import sys
import threading
import time

import numpy as np
import pytest

from flightmath.mavlink_codec import make_codec, mavlink as M
from groundstation import cli
from groundstation.calibrate import rc
from groundstation.calibrate.commands import DEFAULT_FIRMWARE
from groundstation.calibrate.toml_out import write_config_with_table
from groundstation.sitl import Emulator


def stick_session(seed=3):
    """The pilot's procedure on the SITL transmitter; RC_CHANNELS as the vehicle sends it."""
    from firmware_sim import configs
    from firmware_sim.firmware.endpoint import Endpoint
    from firmware_sim.firmware.param_table import ParamStore
    from firmware_sim.sitl import PilotInput as P, Sitl
    fw = configs.load_firmware()
    sitl = Sitl(configs.load_vehicle(), fw, configs.load_world(), configs.load_sensors(), seed=seed)
    sitl.attach_endpoint(Endpoint(sitl.firmware, ParamStore(fw)))
    gcs, parser = make_codec(255, 190), make_codec(255, 190)
    rx = gcs.encode(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_RC_CHANNELS, 50, 1))
    moves = [P(roll=1), P(roll=-1), P(pitch=1), P(pitch=-1), P(throttle=1), P(throttle=0.3),
             P(yaw=1, throttle=0.3), P(yaw=-1, throttle=0.3)]   # yaw with throttle up: never arms
    script = [(0.5 + 0.4 * (i + 1), m) for i, m in enumerate(moves)]
    script.append((script[-1][0] + 1.5, P()))                   # sticks released
    t, ch = [], []
    for until, pilot in script:
        while sitl.world.t_s < until - 1e-9:
            for msg in parser.parse_buffer(sitl.step(pilot, rx)) or []:
                if msg.get_type() == "RC_CHANNELS":
                    t.append(msg.time_boot_ms / 1000)
                    ch.append([msg.chan1_raw, msg.chan2_raw, msg.chan3_raw, msg.chan4_raw])
            rx = b""
    assert not sitl.firmware.armed
    return np.array(t), np.array(ch)


def test_recovers_the_transmitter_end_points():
    from firmware_sim import configs
    truth = configs.load_sensors().rc
    cal = rc.calibrate(*stick_session())
    print(rc.describe(cal))
    assert cal.min_us == tuple(truth.min_us[:4])
    assert cal.max_us == tuple(truth.max_us[:4])
    for i in (0, 1, 3):                      # roll, pitch, yaw spring back to centre
        assert cal.centre_us[i] == truth.centre_us[i]
    assert cal.centre_us[2] == (truth.min_us[2] + truth.max_us[2]) // 2


def test_the_firmware_maps_full_stick_to_20_degrees_with_the_written_config(tmp_path):
    from firmware_sim import configs
    from firmware_sim.firmware.sticks import sticks_from_rc, stabilize_setpoint
    from flightmath.quaternion import to_euler
    truth = configs.load_sensors().rc
    cal = rc.calibrate(*stick_session())
    out = tmp_path / "fw.toml"
    write_config_with_table(DEFAULT_FIRMWARE, out, "rc", cal.as_table())
    fw = configs.load_firmware(out)
    assert fw.rc.deadband == configs.load_firmware().rc.deadband      # the rest of [rc] kept

    def setpoint(channels):
        s = sticks_from_rc(channels, fw.rc)
        q, _ = stabilize_setpoint(s, 0.0, 0.01, fw.stabilize)
        return np.degrees(to_euler(q))[:2], s
    lo, mid, hi = truth.min_us, truth.centre_us, truth.max_us
    (roll, _), _ = setpoint([hi[0], mid[1], lo[2], mid[3]])
    assert roll == pytest.approx(20.0, abs=1e-9)
    (roll, _), _ = setpoint([lo[0], mid[1], lo[2], mid[3]])
    assert roll == pytest.approx(-20.0, abs=1e-9)
    (_, pitch), _ = setpoint([mid[0], hi[1], lo[2], mid[3]])
    assert pitch == pytest.approx(-20.0, abs=1e-9)       # stick forward: nose down
    (_, pitch), _ = setpoint([mid[0], lo[1], lo[2], mid[3]])
    assert pitch == pytest.approx(20.0, abs=1e-9)
    (rp, s) = setpoint([mid[0], mid[1], hi[2], mid[3]])
    assert np.allclose(rp, 0.0) and s.yaw == 0.0 and s.throttle == 1.0


@pytest.mark.parametrize("edit, why", [
    (lambda t, ch: ch.__setitem__((slice(None), 1), 1502), r"channel 2 \(pitch\) moved only"),
    (lambda t, ch: ch.__setitem__((slice(-5, None), 0), 1700), r"channel 1 \(roll\) was moving"),
])
def test_bad_sessions_are_refused(edit, why):
    t, ch = stick_session()
    edit(t, ch)
    with pytest.raises(rc.RcCalibrationError, match=why):
        rc.calibrate(t, ch)


@pytest.mark.slow
def test_calibrate_rc_cli_against_the_emulator(tmp_path):
    """`groundstation calibrate rc --connect` on the emulator process; a second
    ground-station client plays the pilot with RC_CHANNELS_OVERRIDE (the bench
    transmitter cannot move), so the truth is the pulses it sent."""
    em = Emulator([sys.executable, "-m", "firmware_sim.cli", "--tcp", "0", "--seed", "4"])
    try:
        port = int(em.wait_ready()["tcp"].rsplit(":", 1)[1])
        lo, mid, hi = (1105, 1096, 1102, 1110), (1503, 1498, 1500, 1494), (1893, 1907, 1899, 1890)
        stop = threading.Event()

        def pilot():
            from groundstation.link.client import VehicleClient
            with VehicleClient(f"tcp:127.0.0.1:{port}", system_id=254) as tx:
                tx.wait_heartbeat(timeout_s=5)
                t0 = time.monotonic()
                while not stop.is_set():
                    k = int((time.monotonic() - t0) / 0.3)
                    ch = list(mid[:2]) + [lo[2], mid[3]]
                    if k < 8:           # each channel to each end, then released
                        i, end = k // 2, (hi if k % 2 == 0 else lo)
                        ch[i] = end[i]
                    tx.send(M.MAVLink_rc_channels_override_message(1, 1, *ch, 0, 0, 0, 0))
                    time.sleep(0.05)
        th = threading.Thread(target=pilot, daemon=True)
        th.start()
        out = tmp_path / "fw.toml"
        code = cli.main(["calibrate", "rc", "--connect", f"tcp:127.0.0.1:{port}", "--duration", "4.5",
                         "--out", str(out), "--send"])
        stop.set()
        th.join(3)
        assert code == 0
        from firmware_sim import configs
        fw = configs.load_firmware(out)
        assert fw.rc.min_us == lo and fw.rc.max_us == hi
        assert fw.rc.centre_us == (mid[0], mid[1], (lo[2] + hi[2]) // 2, mid[3])
    finally:
        em.stop(5.0)
    assert math.isfinite(fw.rc.deadband)
