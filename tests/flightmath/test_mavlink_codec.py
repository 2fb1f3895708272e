"""Signing: verify first, then advance the stream timestamp (DESIGN section 6)."""
import struct

import pytest

from flightmath.mavlink_codec import (MAVLink, key_from_passphrase, make_codec, mavlink,
                                      signing_timestamp)

KEY = key_from_passphrase("test passphrase")


def signed_arm(sender) -> bytes:
    msg = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                               1, 0, 0, 0, 0, 0, 0)
    return bytes(msg.pack(sender))


def forge_future(packet: bytes) -> bytes:
    """Same packet with a far-future timestamp and a garbage signature."""
    buf = bytearray(packet)
    buf[-12:-6] = struct.pack("<IH", 0xFFFFFFFF, 0xFFFF)
    buf[-6:] = b"\x00" * 6
    return bytes(buf)


def accepted(receiver, data: bytes) -> list:
    return [m for m in (receiver.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


def test_pymavlink_base_class_has_the_lockout_defect():
    """The oracle for why we override: the stock codec is locked out by one forgery."""
    sender = make_codec(255, 190, KEY, initial_timestamp=signing_timestamp(1.8e9))
    stock = MAVLink(None, srcSystem=1, srcComponent=1)
    stock.robust_parsing = True
    stock.signing.secret_key = KEY
    stock.signing.allow_unsigned_callback = lambda *_: False
    assert len(accepted(stock, signed_arm(sender))) == 1
    accepted(stock, forge_future(signed_arm(sender)))
    assert accepted(stock, signed_arm(sender)) == []   # the genuine sender is now refused


def test_forged_future_packet_does_not_lock_out_the_sender():
    sender = make_codec(255, 190, KEY, initial_timestamp=signing_timestamp(1.8e9))
    vehicle = make_codec(1, 1, KEY)
    assert len(accepted(vehicle, signed_arm(sender))) == 1
    assert accepted(vehicle, forge_future(signed_arm(sender))) == []
    assert len(accepted(vehicle, signed_arm(sender))) == 1


def test_replayed_and_unsigned_packets_are_refused():
    sender = make_codec(255, 190, KEY, initial_timestamp=signing_timestamp(1.8e9))
    vehicle = make_codec(1, 1, KEY)
    packet = signed_arm(sender)
    assert len(accepted(vehicle, packet)) == 1
    assert accepted(vehicle, packet) == []                       # replay
    plain = make_codec(255, 190)
    assert accepted(vehicle, signed_arm(plain)) == []            # unsigned
    radio = mavlink.MAVLink_radio_status_message(200, 190, 50, 40, 80, 0, 0).pack(plain)
    assert [m.get_type() for m in accepted(vehicle, bytes(radio))] == ["RADIO_STATUS"]


def test_wrong_key_is_refused_and_key_length_checked():
    sender = make_codec(255, 190, key_from_passphrase("other"),
                        initial_timestamp=signing_timestamp(1.8e9))
    vehicle = make_codec(1, 1, KEY)
    assert accepted(vehicle, signed_arm(sender)) == []
    with pytest.raises(ValueError, match="32 bytes"):
        make_codec(1, 1, b"short")


def _lossy_stream(seed, n=400, p_loss=0.05):
    """n HEARTBEAT/ATTITUDE packets with each byte lost with probability p."""
    import numpy as np
    rng = np.random.default_rng(seed)
    tx = make_codec(1, 1)
    packets = []
    for k in range(n):
        msg = (mavlink.MAVLink_attitude_message(k, 0.1, 0.2, 0.3, 0, 0, 0) if k % 2 else
               mavlink.MAVLink_heartbeat_message(2, 3, 0, k % 256, 0, 3))
        packets.append(bytes(msg.pack(tx)))
    stream = b"".join(packets)
    keep = rng.random(len(stream)) >= p_loss
    lossy = bytes(b for b, k in zip(stream, keep) if k)
    # Packets that survived byte for byte: the most any parser can recover.
    intact, pos = 0, 0
    for pkt in packets:
        intact += bool(keep[pos:pos + len(pkt)].all())
        pos += len(pkt)
    return lossy, intact


def _count_good(codec, data):
    good = 0
    for i in range(0, len(data), 64):       # arrive in UART-sized chunks
        good += sum(m.get_type() in ("HEARTBEAT", "ATTITUDE")
                    for m in codec.parse_buffer(data[i:i + 64]) or [])
    return good


def test_resync_recovers_every_intact_packet_after_byte_loss():
    stock = MAVLink(None, srcSystem=255, srcComponent=190)
    stock.robust_parsing = True
    total_stock = total_ours = total_intact = 0
    for seed in range(5):
        lossy, intact = _lossy_stream(seed)
        total_stock += _count_good(stock, lossy)
        total_ours += _count_good(make_codec(255, 190), lossy)
        total_intact += intact
    print(f"intact {total_intact}, stock parser {total_stock}, resync parser {total_ours}")
    assert total_ours >= 0.97 * total_intact
    assert total_ours > total_stock


def test_a_frame_that_swallows_the_next_packet_gives_it_back():
    """A corrupt length byte claims the whole next packet, to the end of what has
    arrived: the stock parser drops both, ours keeps the genuine one; an id outside
    the dialect is BAD_DATA too, and the packet after it is found."""
    tx = make_codec(1, 1)
    hb = tx.encode(mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3))
    att = tx.encode(mavlink.MAVLink_attitude_message(7, 0.1, 0.2, 0.3, 0, 0, 0))
    bad = bytearray(hb)
    bad[1] = len(hb) - 12 + len(att)          # payload length claims the attitude packet too
    stock = MAVLink(None, srcSystem=255, srcComponent=190)
    stock.robust_parsing = True
    assert [m.get_type() for m in stock.parse_buffer(bytes(bad) + att)] == ["BAD_DATA"]
    got = make_codec(255, 190).parse_buffer(bytes(bad) + att)
    assert [m.get_type() for m in got if m.get_type() != "BAD_DATA"] == ["ATTITUDE"]
    assert got[-1].time_boot_ms == 7

    unknown = bytearray(hb)
    unknown[7:10] = b"\xee\xee\x00"           # message id 0x00eeee: not in the dialect
    rx = make_codec(255, 190)
    got = rx.parse_buffer(bytes(unknown) + att)
    assert got[0].get_type() == "BAD_DATA" and "unknown message id" in got[0].reason
    assert [m.get_type() for m in got[1:] if m.get_type() != "BAD_DATA"] == ["ATTITUDE"]


def test_only_public_pymavlink_api_is_used():
    """pymavlink is not pinned: a name-mangled private method (``_MAVLink__...``)
    could vanish in any release, so the codec must not reach for one."""
    import inspect
    import flightmath.mavlink_codec as codec
    assert "_MAVLink__" not in inspect.getsource(codec)


def test_encode_advances_the_sequence_number():
    tx, rx = make_codec(1, 1), make_codec(255, 190)
    hb = mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3)
    data = b"".join(tx.encode(hb) for _ in range(300))
    seqs = [m.get_seq() for m in rx.parse_buffer(data)]
    assert seqs == [k % 256 for k in range(300)]


def test_key_file_formats():
    from flightmath.mavlink_codec import key_from_file_contents
    raw = bytes(range(32))
    assert key_from_file_contents(raw) == raw
    assert key_from_file_contents(raw.hex().encode() + b"\n") == raw
    assert key_from_file_contents(b"test passphrase\n") == KEY
    with pytest.raises(ValueError, match="empty key file"):
        key_from_file_contents(b"  \n", "k.txt")


def test_a_corrupt_header_is_refused_at_once_not_after_its_claimed_length():
    """A header claiming 240 bytes of an id the dialect lacks (or more bytes than its
    message has) is refused when its 10 header bytes are in: the packet behind it is
    read at once, not after 240 more bytes have come (0.2 s of setpoints here)."""
    tx = make_codec(255, 190)
    sp = tx.encode(mavlink.MAVLink_set_attitude_target_message(5, 1, 1, 0b111, [1, 0, 0, 0],
                                                               0, 0, 0, 0.45))
    for header in (b"\xfd\xf0\x00\x00\x07\x01\x01\xee\xee\x00",     # unknown id, 240 B
                   b"\xfd\xf0\x00\x00\x07\x01\x01\x52\x00\x00",     # SET_ATTITUDE_TARGET, 240 B > 39
                   b"\xfd\x05\x40\x00\x07\x01\x01\x00\x00\x00"):    # incompatible flag 0x40
        rx = make_codec(1, 1)
        got = rx.parse_buffer(header + sp) or []
        assert [m.get_type() for m in got if m.get_type() != "BAD_DATA"] == ["SET_ATTITUDE_TARGET"], header
        assert got[0].get_type() == "BAD_DATA" and got[0].reason.startswith("header:")
    stock = MAVLink(None, srcSystem=1, srcComponent=1)       # the stock parser waits
    stock.robust_parsing = True
    assert not [m for m in stock.parse_buffer(b"\xfd\xf0\x00\x00\x07\x01\x01\xee\xee\x00" + sp) or []
                if m.get_type() != "BAD_DATA"]


def test_one_lost_byte_never_holds_the_setpoints_past_the_vehicle_timeout():
    """A ground station's stream in flight (setpoints at 25 Hz, heartbeat and TIMESYNC
    at 1 Hz: 1.3 kB/s) at 57600 baud, one byte lost at a random place, fed to the parser tick by tick
    (10 ms): the longest wait between two setpoints read stays under the firmware's
    0.2 s setpoint timeout in every trial (before the header check: 3 % of trials
    went past it, measured on a recorded flight's stream)."""
    import numpy as np
    tx = make_codec(255, 190)
    packets = []
    for k in range(120):
        packets.append((0.04 * k, tx.encode(mavlink.MAVLink_set_attitude_target_message(
            40 * k, 1, 1, 0b111, [0.999, 0.01, -0.02, 0.03], 0, 0, 0, 0.47))))
        if k % 25 == 0:
            packets.append((0.04 * k, tx.encode(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))))
            packets.append((0.04 * k, tx.encode(mavlink.MAVLink_timesync_message(0, 123456789 * k))))
    times, data, t = [], bytearray(), 0.0
    for start, pkt in packets:
        t = max(t, start)
        for b in pkt:
            times.append(t)
            data.append(b)
            t += 10 / 57600
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(150):
        i = int(rng.integers(len(data) // 4, 3 * len(data) // 4))
        d, tt = data[:i] + data[i + 1:], times[:i] + times[i + 1:]
        rx, read_at, k = make_codec(1, 1), [], 0
        for tick in np.arange(0.01, tt[-1] + 0.02, 0.01):
            j = k
            while j < len(d) and tt[j] <= tick:
                j += 1
            read_at += [tick for m in rx.parse_buffer(bytes(d[k:j])) or []
                        if m.get_type() == "SET_ATTITUDE_TARGET"]
            k = j
        worst = max(worst, float(np.max(np.diff(read_at))))
    assert worst < 0.2, worst
