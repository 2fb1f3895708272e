"""The SITL video link's wire format, shared by sender and receiver (no I/O).

Each frame is a 56-byte little-endian header, then ``width*height`` bytes of
8-bit grey pixels, row-major:

    magic "FLVF" | version u16 | header length u16 | seq u32 |
    capture time, vehicle (sim) microseconds i64 | capture time, host ns i64 |
    width u16 | height u16 | payload length u32 | flags u32 |
    radio bytes u64 | sent time, host ns i64

The sim-time stamp lets a ground station line frames up with telemetry
without any clock mapping.  Host times are on the machine's monotonic clock
(both processes share it) -- except in lockstep, where the host clock *is*
the simulation clock and both host times are sim times.

Lockstep (``flags & LOCKSTEP``).  The simulation stops after sending the
frame until the ground station answers with an :data:`ACK` (magic "FLVA",
the frame's seq u32, and the total bytes the ground station has written to
its radio port so far u64).  ``radio bytes`` is the total the radio had
delivered to the ground station's port before the frame was sent.  Byte
counts, not timing, are what make the two processes agree on what each has
seen: the ground station reads exactly ``radio bytes`` from its port before
it handles the frame, and the simulation takes exactly the acknowledged
count from the radio port before it goes on, so a run is the same however
the operating system schedules the processes.
"""
from __future__ import annotations

import struct

MAGIC = b"FLVF"
VERSION = 2
HEADER = struct.Struct("<4sHHIqqHHIIQq")
assert HEADER.size == 56
LOCKSTEP = 1

ACK_MAGIC = b"FLVA"
ACK = struct.Struct("<4sIQ")
assert ACK.size == 16


def pack_header(seq: int, t_vehicle_us: int, t_host_ns: int, width: int, height: int, *,
                flags: int = 0, radio_bytes: int = 0, t_sent_ns: int = 0) -> bytes:
    return HEADER.pack(MAGIC, VERSION, HEADER.size, seq & 0xFFFFFFFF, t_vehicle_us, t_host_ns,
                       width, height, width * height, flags, radio_bytes, t_sent_ns)


def unpack_header(buf: bytes, name: str = "video stream") -> dict:
    """The header's fields; ValueError naming ``name`` for anything else."""
    if len(buf) < HEADER.size:
        raise ValueError(f"{name}: header of {len(buf)} B, expected {HEADER.size} B")
    magic, version, hlen, seq, t_v, t_h, w, h, n, flags, radio, t_sent = HEADER.unpack_from(buf)
    if magic != MAGIC:
        raise ValueError(f"{name}: bad magic {magic!r} (expected {MAGIC!r}), not a video stream")
    if version != VERSION or hlen != HEADER.size:
        raise ValueError(f"{name}: version {version} header {hlen} B "
                         f"(this side speaks version {VERSION}, {HEADER.size} B)")
    if n != w * h:
        raise ValueError(f"{name}: payload {n} B for a {w}x{h} 8-bit frame")
    if flags & ~LOCKSTEP:
        raise ValueError(f"{name}: unknown flags 0x{flags:x}")
    return dict(seq=seq, t_vehicle_us=t_v, t_host_ns=t_h, width=w, height=h, payload_len=n,
                lockstep=bool(flags & LOCKSTEP), radio_bytes=radio, t_sent_ns=t_sent)


def pack_ack(seq: int, ground_tx_bytes: int) -> bytes:
    return ACK.pack(ACK_MAGIC, seq & 0xFFFFFFFF, ground_tx_bytes)


def unpack_ack(buf: bytes, name: str = "video stream") -> tuple[int, int]:
    """``(seq, ground_tx_bytes)``; ValueError naming ``name`` for anything else."""
    magic, seq, n = ACK.unpack(buf)
    if magic != ACK_MAGIC:
        raise ValueError(f"{name}: bad lockstep ack magic {magic!r} (expected {ACK_MAGIC!r})")
    return seq, n
