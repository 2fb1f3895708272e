"""MAVLink 2 codec for both ends of the radio link (no I/O here).

pymavlink's generated ``MAVLink`` class, ardupilotmega dialect, imported
directly (never chosen by environment variables), driven with bytes in and
bytes out: ``codec.parse_buffer(data)`` and ``codec.encode(msg)``.

Signing.  pymavlink 2.4.50's ``check_signature`` records a stream's
timestamp *before* it verifies the signature, so one forged packet carrying a
far-future timestamp makes every later genuine packet look like a replay and
locks the real sender out.  The MAVLink spec (signing, "timestamp") says a
packet's timestamp may only advance the stream after its signature checked.
:class:`SigningCodec` verifies first, then applies the replay rule, then
advances; tests/flightmath/test_mavlink_codec.py shows both the defect in the
base class and its absence here.
"""
from __future__ import annotations

import hashlib
import hmac

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .params import ConfigError

MAVLink = mavlink.MAVLink
MAVError = mavlink.MAVError

# Signing timestamps count 10 us units from 2015-01-01T00:00:00Z.
SIGNING_EPOCH_UNIX_S = 1420070400
SIGNING_TICKS_PER_S = 100_000
# A stream seen for the first time may start at most this far behind our own timestamp
# (pymavlink's and ArduPilot's rule), in signing ticks.
NEW_STREAM_MAX_LAG = 60 * SIGNING_TICKS_PER_S
# Messages that a signed link still accepts unsigned: the radio's own status
# (an XBee or SiK radio injects it and cannot sign), as ArduPilot allows.
DEFAULT_UNSIGNED_OK = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})


def signing_timestamp(unix_time_s: float) -> int:
    return int((unix_time_s - SIGNING_EPOCH_UNIX_S) * SIGNING_TICKS_PER_S)


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte secret MAVProxy's ``signing setup PASSPHRASE`` derives."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


class KeyFileError(ConfigError):
    """A signing key file is missing, unreadable or holds no usable key; names the file."""

    def __init__(self, path, problem: str):
        super().__init__(str(path), "signing key", problem)


_KEY_FORMS = "a key file holds 32 raw bytes, 64 hex digits or a passphrase line"


def key_from_file_contents(data: bytes, name: str = "key file") -> bytes:
    """A key file holds 32 raw bytes, 64 hex digits, or a passphrase line.

    Anything else is a :class:`KeyFileError` naming ``name``: an empty file,
    bytes that are not text (a raw key cut short), a line of 32 or more hex
    digits but not 64 (a hex key cut short), or more than one line.  A short
    line of hex digits ("1234") is a passphrase, as MAVProxy would take it."""
    if len(data) == 32:
        return bytes(data)
    try:
        text = bytes(data).decode("utf-8").strip()
    except UnicodeDecodeError:
        raise KeyFileError(name, f"{len(data)} bytes that are not text; {_KEY_FORMS}") from None
    if not text:
        raise KeyFileError(name, f"empty key file; {_KEY_FORMS}")
    if not text.isprintable():
        raise KeyFileError(name, f"not one line of printable text; {_KEY_FORMS}")
    if all(c in "0123456789abcdefABCDEF" for c in text):
        if len(text) == 64:
            return bytes.fromhex(text)
        if len(text) >= 32:     # a hex key cut short or run on, not a passphrase anyone types
            raise KeyFileError(name, f"{len(text)} hex digits; a hex key has 64")
    return key_from_passphrase(text)


def read_key_file(path) -> bytes:
    """The 32-byte signing key in the file ``path`` (``--key`` of both programs)."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as exc:
        raise KeyFileError(path, f"cannot read it ({exc.strerror or exc})") from None
    return key_from_file_contents(data, str(path))


class SigningCodec(MAVLink):
    """pymavlink's codec with signature verification in the spec's order and
    byte-level resynchronisation after a corrupt packet.

    Resync: stock robust parsing discards the whole frame a corrupt length
    byte claims, so one lost byte on a radio link also destroys the packets
    that follow it.  After a frame fails to decode (bad CRC, bad flags,
    unknown id), this parser rewinds to the byte after that frame's start
    marker and scans again, so the next genuine packet is found wherever it
    starts.  A frame that decoded but failed its signature is not rescanned:
    its framing was sound.  Messages with ids outside the dialect cannot be
    CRC-checked, so they are treated as corrupt too.
    """

    def encode(self, msg) -> bytes:
        """Pack (and sign) ``msg`` and advance the sequence number.

        ``msg.pack(codec)`` alone leaves ``seq`` where it was (only pymavlink's
        file-writing ``send`` advances it), so a receiver could not count loss.
        """
        data = bytes(msg.pack(self))
        self.seq = (self.seq + 1) % 256
        return data

    def decode(self, msgbuf):
        """pymavlink's ``decode``, except that an id we have no CRC_EXTRA for is an
        error: it cannot be checked, and on a noisy link it is far more likely
        corruption than a real message.  (Robust parsing turns it into BAD_DATA.)"""
        m = super().decode(msgbuf)
        if m.get_type().startswith("UNKNOWN_"):
            raise MAVError("unknown message id: not verifiable")
        return m

    def parse_char(self, c):
        """pymavlink's ``parse_char``, with the header checked first and the resync
        after: a frame that started with a marker but did not decode (bad CRC, bad
        flags, unknown id; not a bad signature) gives back all its bytes after the
        marker, to be scanned again.

        Only public parts of pymavlink are used: ``parse_char``, ``decode``, the
        parse buffer ``buf``/``buf_index``, the ``total_*`` counters it keeps and
        BAD_DATA's ``data``/``reason``."""
        self.buf.extend(c)
        self.total_bytes_received += len(c)
        bad = self._bad_header()
        if bad is not None:
            return bad
        m = super().parse_char(b"")
        if (m is not None and m.get_type() == "BAD_DATA" and len(m.data) > 1
                and m.data[0] in (mavlink.PROTOCOL_MARKER_V1, mavlink.PROTOCOL_MARKER_V2)
                and "signature" not in str(m.reason)):
            # The frame's bytes were consumed (and the buffer possibly emptied): put
            # back all but its marker in front of what is still unread.
            self.buf = bytearray(m.data[1:]) + self.buf[self.buf_index:]
            self.buf_index = 0
        return m

    def _bad_header(self):
        """BAD_DATA for a marker whose header cannot be a real frame, decided as soon
        as the header is in: flags other than signed, an id outside the dialect, or a
        length beyond that message's payload (MAVLink 2 truncates, never pads).

        Without it a corrupt header -- a lost byte shifts a payload byte into the
        length, or a lost marker lets one inside a payload start a frame -- makes the
        parser wait for up to 255 bytes that are no frame before it can fail and
        resync: on a 57600-baud link carrying 1 kB/s of setpoints that is a quarter
        of a second in which no setpoint is read, past the vehicle's setpoint
        timeout.  (The MAVLink C library checks the length at the header too.)"""
        i, buf = self.buf_index, self.buf
        n = len(buf) - i
        if n < 1:
            return None
        marker = buf[i]
        if marker == mavlink.PROTOCOL_MARKER_V2 and n >= mavlink.HEADER_LEN_V2:
            length, incompat = buf[i + 1], buf[i + 2]
            msgid = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
            if incompat & ~mavlink.MAVLINK_IFLAG_SIGNED:
                why = f"invalid incompat_flags 0x{incompat:x}"
            else:
                why = _length_problem(msgid, length, truncated=True)
        elif marker == mavlink.PROTOCOL_MARKER_V1 and n >= mavlink.HEADER_LEN_V1:
            why = _length_problem(buf[i + 5], buf[i + 1], truncated=False)
        else:
            return None
        if why is None:
            return None
        self.buf_index += 1                  # drop the marker; scan on from the next byte
        self.total_receive_errors += 1
        return mavlink.MAVLink_bad_data(bytearray([marker]), "header: " + why)

    def check_signature(self, msgbuf, srcSystem, srcComponent):  # noqa: N803 (pymavlink's names)
        signing = self.signing
        h = hashlib.sha256()
        h.update(signing.secret_key)
        h.update(msgbuf[:-6])
        if not hmac.compare_digest(h.digest()[:6], bytes(msgbuf[-6:])):
            return False  # a forged packet must not touch any timestamp
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        stream = (msgbuf[-13], srcSystem, srcComponent)
        last = signing.stream_timestamps.get(stream)
        if last is not None:
            if timestamp <= last:
                return False  # replayed or reordered
        elif timestamp + NEW_STREAM_MAX_LAG < signing.timestamp:
            return False  # a "new" stream more than a minute in the past
        signing.stream_timestamps[stream] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True


def _length_problem(msgid: int, length: int, truncated: bool) -> str | None:
    """Why a header's (id, payload length) cannot be a frame of the dialect, or None."""
    cls = mavlink.mavlink_map.get(msgid)
    if cls is None:
        return f"unknown message id {msgid}: not verifiable"
    size = cls.unpacker.size             # every field, extensions included
    if length > size or (truncated and length < 1):
        return f"payload length {length} for {cls.msgname} (at most {size})"
    return None


def make_codec(system_id: int, component_id: int, key: bytes | None = None, *,
               link_id: int = 0, initial_timestamp: int = 0,
               unsigned_ok: frozenset[int] = DEFAULT_UNSIGNED_OK) -> SigningCodec:
    """A codec with robust parsing (bad bytes become BAD_DATA, never exceptions).

    With ``key`` set, every outgoing packet is signed and an incoming packet
    is accepted only if correctly signed with a fresh timestamp, except the
    message ids in ``unsigned_ok``.
    """
    codec = SigningCodec(None, srcSystem=system_id, srcComponent=component_id)
    codec.robust_parsing = True
    if key is not None:
        if len(key) != 32:
            raise ValueError(f"a MAVLink signing key is 32 bytes, got {len(key)}")
        codec.signing.secret_key = bytes(key)
        codec.signing.sign_outgoing = True
        codec.signing.link_id = link_id
        codec.signing.timestamp = initial_timestamp
        codec.signing.allow_unsigned_callback = lambda _codec, msg_id: msg_id in unsigned_ok
    return codec
