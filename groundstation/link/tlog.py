"""Telemetry logs (``.tlog``) in MAVProxy's format.

A ``.tlog`` is a plain concatenation of records, one per MAVLink packet, sent
or received: an 8-byte big-endian unsigned count of microseconds since the
Unix epoch, then the packet's raw bytes exactly as they crossed the link
(``struct.pack(">Q", t_us) + packet``).  There is no file header and no
direction flag, which is what MAVProxy writes and what pymavlink's
``mavlogdump.py``, MAVExplorer and Mission Planner read.

:class:`TlogWriter` is safe to call from several threads (reader and sender).
It flushes when a write finds the last flush ``flush_interval_s`` old, and a
periodic caller (the client's 1 Hz heartbeat) calls :meth:`TlogWriter.poll`
so buffered records never wait longer than that when the link goes quiet.
"""
from __future__ import annotations

import struct
import threading
import time
from pathlib import Path

_HEADER = struct.Struct(">Q")


def unix_time_us() -> int:
    return time.time_ns() // 1000


class TlogWriter:
    def __init__(self, path, *, flush_interval_s: float = 1.0, clock=time.monotonic,
                 wall_time_us=unix_time_us):
        self.path = Path(path)
        self.flush_interval_s = flush_interval_s
        self._clock, self._wall_time_us = clock, wall_time_us
        self._file = open(self.path, "ab")
        self._lock = threading.Lock()
        self._last_flush = clock()
        self.records = 0

    def write(self, packet: bytes, t_unix_us: int | None = None) -> None:
        """Append one packet, stamped now unless ``t_unix_us`` is given."""
        t_us = self._wall_time_us() if t_unix_us is None else t_unix_us
        record = _HEADER.pack(t_us) + bytes(packet)
        with self._lock:
            if self._file is None:
                return
            self._file.write(record)
            self.records += 1
            self._flush_if_due_locked()

    def poll(self) -> None:
        """Flush if the last flush is ``flush_interval_s`` old."""
        with self._lock:
            if self._file is not None:
                self._flush_if_due_locked()

    def flush(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.flush()
                self._last_flush = self._clock()

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.flush()
                self._file.close()
                self._file = None

    def _flush_if_due_locked(self) -> None:
        now = self._clock()
        if now - self._last_flush >= self.flush_interval_s:
            self._file.flush()
            self._last_flush = now

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def mavlink_packet_length(buf: bytes, start: int = 0) -> int:
    """Length of the MAVLink 1 or 2 packet starting at ``buf[start]``."""
    magic = buf[start]
    if magic == 0xFD:
        signed = buf[start + 2] & 0x01
        return 12 + buf[start + 1] + (13 if signed else 0)
    if magic == 0xFE:
        return 8 + buf[start + 1]
    raise ValueError(f"byte {start}: 0x{magic:02x} does not start a MAVLink packet")


def read_tlog(path) -> list[tuple[int, bytes]]:
    """``[(t_unix_us, packet), ...]`` from a ``.tlog``; ValueError names a bad offset."""
    data = Path(path).read_bytes()
    out, i = [], 0
    while i < len(data):
        if i + 11 > len(data):
            raise ValueError(f"{path}: truncated record at byte {i}")
        (t_us,) = _HEADER.unpack_from(data, i)
        n = mavlink_packet_length(data, i + 8)
        if i + 8 + n > len(data):
            raise ValueError(f"{path}: truncated packet at byte {i + 8}")
        out.append((t_us, data[i + 8:i + 8 + n]))
        i += 8 + n
    return out
