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
