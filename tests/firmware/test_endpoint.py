"""The firmware's MAVLink endpoint driven tick by tick by a real pymavlink codec."""
import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavutil

from firmware_sim.firmware import param_table
from firmware_sim.sitl import PilotInput
from flightmath import quaternion as Q
from flightmath.mavlink_codec import make_codec, mavlink as M

from .harness import Harness, arm_in_guided


def test_heartbeat_names_the_mode_as_arducopter_does():
    h = Harness()
    h.tick(101)
    hb = h.of_type("HEARTBEAT")[-1]
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert mavutil.mode_string_v10(hb) == "STABILIZE"
    assert h.set_mode(20).result == M.MAV_RESULT_ACCEPTED
    h.tick(100)
    assert mavutil.mode_string_v10(h.of_type("HEARTBEAT")[-1]) == "GUIDED_NOGPS"
    assert h.set_mode(99).result == M.MAV_RESULT_DENIED


def test_arm_refused_with_reason_then_accepted_and_disarmed():
    h = Harness()
    h.tick(5)
    ack = h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == M.MAV_RESULT_DENIED and ack.result_param2 == 1  # gyro calibration
    assert any("gyro calibration" in t.text for t in h.of_type("STATUSTEXT"))
    h.tick(150)
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    h.tick(100)
    assert h.of_type("HEARTBEAT")[-1].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED
    assert not h.sitl.firmware.armed


def test_arm_refused_for_throttle_names_it():
    h = Harness()
    h.pilot = PilotInput(throttle=0.6, mode_switch=-1.0)
    h.tick(150)
    ack = h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == M.MAV_RESULT_DENIED and ack.result_param2 == 6
    assert any(t.text.startswith("Arm: throttle not low") for t in h.of_type("STATUSTEXT"))


def test_message_intervals_and_data_streams():
    h = Harness()
    h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 20_000)
    start = len(h.of_type("ATTITUDE_QUATERNION"))
    h.tick(100)
    assert len(h.of_type("ATTITUDE_QUATERNION")) - start == pytest.approx(50, abs=1)
    h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, -1)
    start = len(h.of_type("ATTITUDE_QUATERNION"))
    h.tick(50)
    assert len(h.of_type("ATTITUDE_QUATERNION")) == start
    h.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_EXTRA3, 10, 1))
    h.tick(101)
    d = h.of_type("DISTANCE_SENSOR")
    assert len(d) >= 9 and d[-1].orientation == M.MAV_SENSOR_ROTATION_PITCH_270
    assert d[-1].current_distance == pytest.approx(15, abs=3)   # gear height on the deck, cm


def test_attitude_quaternion_is_the_observer_estimate():
    h = Harness()
    h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 10_000)
    h.tick(200)
    aq = h.of_type("ATTITUDE_QUATERNION")[-1]
    np.testing.assert_allclose([aq.q1, aq.q2, aq.q3, aq.q4], h.sitl.firmware.status.q, atol=1e-6)
    assert aq.time_boot_ms == 10 * h.sitl.firmware.tick_count  # stamped at the sample time


def test_parameter_list_set_range_check_and_persistence(tmp_path):
    eeprom = tmp_path / "eeprom.txt"
    h = Harness(eeprom=eeprom)
    h.send(M.MAVLink_param_request_list_message(1, 1))
    h.tick(60)
    values = h.of_type("PARAM_VALUE")
    n = len(param_table.NAMES)
    assert {v.param_index for v in values} == set(range(n)) and values[0].param_count == n
    by_name = {v.param_id: v.param_value for v in values}
    assert by_name["ATT_ALPHA"] == pytest.approx(4.2) and by_name["OBSC_KB"] == 32.0
    # A good value is applied live and echoed; a bad one is refused with the old value.
    h.send(M.MAVLink_param_set_message(1, 1, b"ATT_ALPHA", 3.5, M.MAV_PARAM_TYPE_REAL32))
    h.tick(2)
    assert h.of_type("PARAM_VALUE")[-1].param_value == pytest.approx(3.5)
    assert h.sitl.firmware.params.attitude.alpha_n_m == 3.5
    h.send(M.MAVLink_param_set_message(1, 1, b"ATT_ALPHA", -1.0, M.MAV_PARAM_TYPE_REAL32))
    h.tick(2)
    assert h.of_type("PARAM_VALUE")[-1].param_value == pytest.approx(3.5)
    assert any("ATT_ALPHA" in t.text and "range" in t.text for t in h.of_type("STATUSTEXT"))
    h.send(M.MAVLink_param_set_message(1, 1, b"OBS_TYPE", 1.0, M.MAV_PARAM_TYPE_REAL32))
    h.tick(2)
    assert h.sitl.firmware.observer.kind == "standard"
    # A restart reads the EEPROM (saved by the writer thread: wait for it).
    assert h.store.flush()
    h2 = Harness(eeprom=eeprom)
    assert h2.sitl.firmware.params.attitude.alpha_n_m == 3.5
    assert h2.sitl.firmware.params.observer.kind == "standard"


def test_bad_setpoints_rejected_counted_reported_once():
    h = Harness()
    arm_in_guided(h)
    for q in ([math.nan, 0, 0, 0], [1.0, 0.0, 0.0, 0.05], [0.9, 0, 0, 0]):  # norms nan, 1.00125, 0.9
        h.setpoint(q, 0.3)
        h.tick()
    h.setpoint([1, 0, 0, 0], math.inf)
    h.tick()
    assert h.ep.counters["setpoints_rejected"] == 4
    texts = [t.text for t in h.of_type("STATUSTEXT") if "SET_ATTITUDE_TARGET" in t.text]
    assert len(texts) == 1
    h.setpoint([1, 0, 0, 0.0005], 0.3)   # off by 5e-4: within tolerance, accepted
    h.tick()
    assert h.ep.counters["setpoints_accepted"] == 1


def test_setpoints_stop_level_within_0_2_s_plus_two_ticks():
    h = Harness()
    arm_in_guided(h)
    tilt_q = Q.from_euler(0.1, 0.0, 0.0)
    hover = h.vehicle.mass_kg * 9.81 / h.vehicle.max_collective_thrust_n
    for _ in range(100):
        h.setpoint(tilt_q, hover)
        h.tick()
    fw = h.sitl.firmware
    np.testing.assert_allclose(fw.status.q_desired, tilt_q, atol=1e-9)
    last = fw.tick_count
    level_at = None
    for _ in range(60):
        h.tick()
        roll = Q.to_euler(fw.status.q_desired)[0]
        if level_at is None and abs(roll) < 1e-9:
            level_at = fw.tick_count
    assert level_at is not None
    assert (level_at - last) <= 20 + 2
    assert fw.mode == 2 and any("setpoint timeout" in t.text for t in h.of_type("STATUSTEXT"))
    h.tick(100)
    assert fw.mode == 2   # never returns to GUIDED_NOGPS by itself


def test_heartbeats_stop_land_after_5_s():
    h = Harness()
    arm_in_guided(h)
    h.set_mode(2)
    h.tick(50)
    h.heartbeats = False
    stopped = h.sitl.firmware.tick_count
    # The last GCS heartbeat went out on the last multiple of 100 ticks before stopping.
    last_sent = (stopped - 1) // 100 * 100
    while h.sitl.firmware.mode != 9:
        h.tick()
        assert h.sitl.firmware.tick_count - last_sent < 700
    elapsed = (h.sitl.firmware.tick_count - 1 - last_sent) * 0.01
    assert elapsed == pytest.approx(5.0, abs=0.1)


def test_wrong_target_and_garbage_are_ignored_and_counted():
    h = Harness()
    h.send(M.MAVLink_command_long_message(7, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    rng = np.random.default_rng(0)
    h.pending += rng.integers(0, 256, 500, dtype=np.uint8).tobytes()
    h.tick(3)
    assert h.ep.counters["rx_wrong_target"] == 1
    assert h.ep.counters["rx_bad_data"] > 0
    assert h.set_mode(20).result == M.MAV_RESULT_ACCEPTED   # valid traffic resumes


def test_signing_refuses_unsigned_and_replayed_arm():
    from flightmath.mavlink_codec import key_from_passphrase
    key = key_from_passphrase("bench key")
    h = Harness(key=key, gcs_key=key)
    h.tick(150)
    unsigned = make_codec(255, 190)
    h.pending += bytes(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                      1, 0, 0, 0, 0, 0, 0).pack(unsigned))
    h.tick(3)
    assert not h.sitl.firmware.armed and h.ep.counters["rx_bad_signature"] >= 1
    packet = bytes(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                  1, 0, 0, 0, 0, 0, 0).pack(h.gcs))
    h.pending += packet
    h.tick(3)
    assert h.sitl.firmware.armed
    h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert not h.sitl.firmware.armed
    h.pending += packet      # the same signed arm again: a replay
    h.tick(3)
    assert not h.sitl.firmware.armed


def _valid_packets(codec, rng):
    """A mix of the messages a ground station sends, with random field values."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return [
        M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 0, 0, 0, 0, 3),
        M.MAVLink_command_long_message(1, 1, int(rng.integers(0, 600)), 0, *rng.normal(size=7)),
        M.MAVLink_set_attitude_target_message(0, 1, 1, 7, list(q), 0, 0, 0, float(rng.random())),
        M.MAVLink_param_request_read_message(1, 1, b"ATT_ALPHA", -1),
        M.MAVLink_timesync_message(0, int(rng.integers(0, 2**62))),
        M.MAVLink_rc_channels_override_message(1, 1, *[int(v) for v in rng.integers(900, 2100, 8)]),
        M.MAVLink_request_data_stream_message(1, 1, int(rng.integers(0, 13)), 5, 1),
    ]


def _mutate(packet: bytes, rng) -> bytes:
    kind = rng.integers(0, 6)
    b = bytearray(packet)
    if kind == 0:                                   # bit flips
        for _ in range(rng.integers(1, 4)):
            i = rng.integers(0, len(b))
            b[i] ^= 1 << int(rng.integers(0, 8))
    elif kind == 1:                                 # truncated
        b = b[: rng.integers(1, len(b))]
    elif kind == 2:                                 # bad CRC
        b[-1] ^= 0xFF
    elif kind == 3:                                 # random bytes
        b = bytearray(rng.integers(0, 256, rng.integers(1, 300), dtype=np.uint8).tobytes())
    elif kind == 4:                                 # unknown message id
        if len(b) > 9:
            b[7:10] = bytes([0xEE, 0xEE, 0x00])
    return bytes(b)                                 # kind 5: intact


@functools.lru_cache(maxsize=1)
def _fuzz_harness():
    return Harness()


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1))
@pytest.mark.slow
def test_parser_survives_random_and_mutated_packets(seed):
    """200 examples x 500 packets = 10^5 random and mutated packets, no crash,
    and a valid command right after the junk is still answered."""
    h = _fuzz_harness()
    rng = np.random.default_rng(seed)
    blob = bytearray()
    for _ in range(500):
        pkts = _valid_packets(h.gcs, rng)
        blob += _mutate(bytes(pkts[int(rng.integers(0, len(pkts)))].pack(h.gcs)), rng)
    h.ep.receive(bytes(blob))
    # Resynchronise: a stray length byte may swallow up to one packet's worth.
    h.ep.receive(b"\x00" * 280)
    # The junk is worked off at the per-tick budget; each call is one tick's share.
    for _ in range(len(blob) // 64 + 10):
        if h.ep.rx_backlog == (0, 0):
            break
        h.ep.receive(b"")
    assert h.ep.rx_backlog == (0, 0)
    before = h.ep.counters["tx_packets"]
    h.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                          M.MAVLINK_MSG_ID_SYSTEM_TIME, 0, 0, 0, 0, 0, 0))
    h.ep.receive(h.pending)
    h.pending = b""
    assert h.ep.counters["tx_packets"] >= before + 2   # SYSTEM_TIME and its COMMAND_ACK


def test_status_texts_are_bounded_and_the_newest_still_go_out():
    """A flight that says more than MESSAGES_KEPT texts between two ticks keeps
    only the newest; the sender skips the lost ones instead of indexing past them."""
    from firmware_sim.firmware.loop import MESSAGES_KEPT
    h = Harness()
    h.tick(2)
    for i in range(MESSAGES_KEPT + 40):
        h.sitl.firmware.say(f"note {i}")
    h.tick(2)
    st = h.sitl.firmware.status
    assert len(st.messages) == MESSAGES_KEPT and st.messages_total >= MESSAGES_KEPT + 40
    texts = [t.text for t in h.of_type("STATUSTEXT") if t.text.startswith("note ")]
    assert texts == [f"note {i}" for i in range(40, MESSAGES_KEPT + 40)]
    h.sitl.firmware.say("note after")
    h.tick(1)
    assert h.of_type("STATUSTEXT")[-1].text == "note after"
