"""The SITL video link's wire format, shared by sender and receiver (no I/O).

Each frame is a 40-byte little-endian header, then ``width*height`` bytes of
8-bit grey pixels, row-major:

    magic "FLVF" | version u16 | header length u16 | seq u32 |
    capture time, vehicle (sim) microseconds i64 | capture time, host monotonic ns i64 |
    width u16 | height u16 | payload length u32 | reserved u32

The sim-time stamp lets a lockstep ground station line frames up with
telemetry; the host stamp is when the frame was exposed plus the configured
video latency's start (both processes share the machine's monotonic clock).
"""
from __future__ import annotations

import struct

MAGIC = b"FLVF"
VERSION = 1
HEADER = struct.Struct("<4sHHIqqHHII")
assert HEADER.size == 40


def pack_header(seq: int, t_vehicle_us: int, t_host_ns: int, width: int, height: int) -> bytes:
    return HEADER.pack(MAGIC, VERSION, HEADER.size, seq & 0xFFFFFFFF, t_vehicle_us, t_host_ns,
                       width, height, width * height, 0)


def unpack_header(buf: bytes, name: str = "video stream") -> dict:
    """The header's fields; ValueError naming ``name`` for anything else."""
    magic, version, hlen, seq, t_v, t_h, w, h, n, _ = HEADER.unpack_from(buf)
    if magic != MAGIC:
        raise ValueError(f"{name}: bad magic {magic!r} (expected {MAGIC!r}), not a video stream")
    if version != VERSION or hlen != HEADER.size:
        raise ValueError(f"{name}: version {version} header {hlen} B "
                         f"(this side speaks version {VERSION}, {HEADER.size} B)")
    if n != w * h:
        raise ValueError(f"{name}: payload {n} B for a {w}x{h} 8-bit frame")
    return dict(seq=seq, t_vehicle_us=t_v, t_host_ns=t_h, width=w, height=h, payload_len=n)
