"""The SITL video link: camera frames to the ground station over local TCP.

It stands in for the 5.8 GHz analog transmitter and the USB capture device.
Transport: TCP on 127.0.0.1 (so ``sitl:127.0.0.1:PORT`` names it, as any
other socket would), one client at a time; a new client replaces the old.
The ground-station side is ``groundstation.video.sources.SitlSource``.

Wire format, per frame, little-endian, a fixed 40-byte header then the pixels::

    offset size  field
    0      4     magic  b"FLVF"
    4      2     version (1)
    6      2     header length in bytes (40)
    8      4     seq            u32, the camera's capture index (gaps = drops)
    12     8     t_vehicle_us   i64, capture time in sim/vehicle microseconds
    20     8     t_host_ns      i64, capture time on the host's CLOCK_MONOTONIC
                                (``time.monotonic_ns()``; both processes share it)
    28     2     width  u16
    30     2     height u16
    32     4     payload length u32 (= width * height: 8-bit grey, row-major)
    36     4     reserved (0)
    40     ...   payload

Timing.  :meth:`VideoServer.send` never blocks: it stamps the frame (host
time now, unless given) and queues it.  A sender thread delivers each frame
``latency_s`` after its host capture time.  The queue holds at most
``max_queue`` frames; when full, the *oldest* is dropped (``dropped_queue``).
The socket's send buffer is kept to about two frames so a slow reader backs
frames up into that bounded queue (where they are dropped and counted)
instead of into kernel buffers (where they would arrive stale).  Frames due
while no client is connected are dropped (``dropped_no_client``).
"""
from __future__ import annotations

import socket
import threading
import time
from collections import deque

import numpy as np

from flightmath.video_wire import pack_header

COUNTERS = ("queued", "sent", "bytes_sent", "dropped_queue", "dropped_no_client", "clients")


class VideoServer:
    """Serves frames with capture timestamps to one TCP client on 127.0.0.1."""

    def __init__(self, port: int = 0, latency_s: float = 0.0, max_queue: int = 8,
                 host: str = "127.0.0.1", clock_ns=time.monotonic_ns):
        if latency_s < 0 or max_queue < 1:
            raise ValueError("latency_s must be >= 0 and max_queue >= 1")
        self.latency_s, self.max_queue, self._clock_ns = latency_s, max_queue, clock_ns
        self._listener = socket.create_server((host, port))
        self.port = self._listener.getsockname()[1]
        self.counters = {k: 0 for k in COUNTERS}
        self._queue: deque = deque()
        self._cv = threading.Condition()
        self._client: socket.socket | None = None
        self._closed = False
        self._threads = [threading.Thread(target=self._accept_loop, name="video-accept", daemon=True),
                         threading.Thread(target=self._send_loop, name="video-send", daemon=True)]
        for t in self._threads:
            t.start()

    # ---- the simulation side ---------------------------------------------------------
    def send(self, frame, t_host_ns: int | None = None) -> None:
        """Queue a frame (``image``, ``t_capture_s``, ``seq``); never blocks."""
        img = np.ascontiguousarray(frame.image, dtype=np.uint8)
        if img.ndim != 2:
            raise ValueError(f"video link carries 8-bit grey frames, got shape {img.shape}")
        t_host = self._clock_ns() if t_host_ns is None else int(t_host_ns)
        header = pack_header(int(frame.seq), int(round(frame.t_capture_s * 1e6)), t_host,
                             img.shape[1], img.shape[0])
        item = (t_host + int(round(self.latency_s * 1e9)), header, img.tobytes())
        with self._cv:
            if self._closed:
                raise RuntimeError("video server is closed")
            if len(self._queue) >= self.max_queue:
                self._queue.popleft()
                self.counters["dropped_queue"] += 1
            self._queue.append(item)
            self.counters["queued"] = len(self._queue)
            self._cv.notify()

    def close(self) -> None:
        with self._cv:
            if self._closed:
                return
            self._closed = True
            self._cv.notify_all()
        for s in (self._listener, self._client):
            if s is not None:
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                s.close()
        for t in self._threads:
            t.join(timeout=2.0)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ---- threads ------------------------------------------------------------------------
    def _accept_loop(self):
        while not self._closed:
            try:
                conn, _ = self._listener.accept()
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 2 * 640 * 480)
            with self._cv:
                old, self._client = self._client, conn
                self.counters["clients"] += 1
            if old is not None:
                old.close()

    def _send_loop(self):
        while True:
            with self._cv:
                while not self._closed:
                    if self._queue:
                        wait_s = (self._queue[0][0] - self._clock_ns()) * 1e-9
                        if wait_s <= 0:
                            break
                        self._cv.wait(wait_s)
                    else:
                        self._cv.wait()
                if self._closed:
                    return
                _, header, payload = self._queue.popleft()
                self.counters["queued"] = len(self._queue)
                client = self._client
            if client is None:
                self.counters["dropped_no_client"] += 1
                continue
            try:
                client.sendall(header)
                client.sendall(payload)
            except OSError:                      # the client went away
                with self._cv:
                    if self._client is client:
                        self._client = None
                client.close()
                self.counters["dropped_no_client"] += 1
                continue
            self.counters["sent"] += 1
            self.counters["bytes_sent"] += len(header) + len(payload)
