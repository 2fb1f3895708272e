"""tlog: MAVProxy's record format, byte for byte, and pymavlink's mavlogdump reads it."""
import json
import os
import struct
import subprocess
import sys
import time

from flightmath.mavlink_codec import key_from_passphrase, make_codec, mavlink
from groundstation.link.tlog import TlogWriter, read_tlog

T0_US = 1_700_000_000_123_456


def sample_packets():
    vehicle, gcs = make_codec(1, 1), make_codec(255, 190)
    signed = make_codec(255, 190, key_from_passphrase("k"), initial_timestamp=10**12)
    out = []
    for i in range(3):
        out.append(bytes(mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(vehicle)))
        out.append(bytes(mavlink.MAVLink_attitude_quaternion_message(
            20 * i, 1, 0, 0, 0, 0.1, 0.2, 0.3).pack(vehicle)))
    out.append(bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(gcs)))
    out.append(bytes(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
                     .pack(signed)))
    return out


def test_records_are_8_byte_big_endian_microseconds_then_the_packet(tmp_path):
    path = tmp_path / "a.tlog"
    packets = sample_packets()
    with TlogWriter(path) as w:
        for i, p in enumerate(packets):
            w.write(p, t_unix_us=T0_US + 1000 * i)
    expected = b"".join(struct.pack(">Q", T0_US + 1000 * i) + p for i, p in enumerate(packets))
    assert path.read_bytes() == expected
    assert read_tlog(path) == [(T0_US + 1000 * i, p) for i, p in enumerate(packets)]


def test_default_stamp_is_wall_clock_microseconds(tmp_path):
    path = tmp_path / "b.tlog"
    before = time.time_ns() // 1000
    with TlogWriter(path) as w:
        w.write(sample_packets()[0])
    after = time.time_ns() // 1000
    (t_us, _), = read_tlog(path)
    assert before <= t_us <= after


def test_flushes_within_the_interval_even_when_the_link_goes_quiet(tmp_path):
    path = tmp_path / "c.tlog"
    now = [0.0]
    w = TlogWriter(path, clock=lambda: now[0])
    w.write(sample_packets()[0], t_unix_us=T0_US)
    assert os.path.getsize(path) == 0          # still buffered
    now[0] = 0.5
    w.poll()
    assert os.path.getsize(path) == 0
    now[0] = 1.0
    w.poll()                                    # the client's 1 Hz tick does this
    assert os.path.getsize(path) > 0
    w.close()


def test_mavlogdump_reads_it(tmp_path):
    path = tmp_path / "d.tlog"
    packets = sample_packets()
    with TlogWriter(path) as w:
        for i, p in enumerate(packets):
            w.write(p, t_unix_us=T0_US + 100_000 * i)
    run = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--format", "json",
                          str(path)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    rows = [json.loads(line) for line in run.stdout.splitlines() if line.startswith("{")]
    types = [r["meta"]["type"] for r in rows]
    assert types == ["HEARTBEAT", "ATTITUDE_QUATERNION"] * 3 + ["HEARTBEAT", "COMMAND_LONG"]
    stamps = [r["meta"]["timestamp"] for r in rows]
    assert all(abs(s - (T0_US + 100_000 * i) * 1e-6) < 1e-5 for i, s in enumerate(stamps))
    assert rows[1]["data"]["rollspeed"] == float(struct.unpack("<f", struct.pack("<f", 0.1))[0])
