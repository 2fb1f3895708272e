"""The radio and video links in lockstep: the same byte paths, on the simulation clock.

In real time (:mod:`.radio`, :mod:`.video`) a bridge thread moves bytes when
the wall clock says so; two runs differ by whatever the operating system did.
In lockstep nothing moves unless the simulation loop says so, and every
hand-over is counted in bytes, never waited for by time:

* :class:`LockstepRadio` -- the same two pseudo-terminals and the same radio
  model (:class:`~.radio._Direction`: 8N1 air time, buffer, latency, loss,
  bit flips, seeded), stamped in sim time.  ``take(side, total)`` reads a
  master until exactly ``total`` bytes have come from that side (the writer
  said how many it wrote); ``deliver(now)`` writes what is due by ``now``.
* :class:`LockstepVideo` -- one TCP client; each frame carries the count of
  radio bytes delivered to the ground station so far, and the ground station
  acknowledges it with the count of bytes it has written to its radio port
  (``flightmath.video_wire``).  Sending and waiting for the ack are separate
  calls, so the emulator renders the next frame while the ground station
  computes (``firmware_sim.pacing.LockstepPacing``).
"""
from __future__ import annotations

import errno
import os
import select
import socket
import time

import numpy as np

from flightmath.video_wire import ACK, LOCKSTEP, pack_header, unpack_ack

from .radio import DIRECTIONS, SIDES, PtyPair, RadioParams


class LinkTimeout(RuntimeError):
    """The other process did not do its part within the wall-clock limit."""


class LockstepRadio(PtyPair):
    """The emulated XBee pair on the simulation clock (module docstring)."""

    def __init__(self, params: RadioParams | None = None, seed: int = 0,
                 timeout_s: float = 10.0):
        super().__init__(params, seed, 0.0)
        self.timeout_s = timeout_s
        self.taken = dict.fromkeys(SIDES, 0)        # bytes read from each side's master

    def attach(self) -> dict[str, bool]:
        """Note which sides have their port open (call once both processes are up)."""
        for pty in self._ptys.values():
            pty.attached = not any(ev & (select.POLLHUP | select.POLLERR)
                                   for _, ev in pty.probe.poll(0))
        return {s: p.attached for s, p in self._ptys.items()}

    def delivered(self, direction: str) -> int:
        """Bytes written to the receiving side's port so far."""
        return self._dirs[direction].n["bytes_out"]

    def take(self, side: str, total: int, now_s: float) -> None:
        """Read ``side``'s master until ``total`` bytes have come from it in
        all, and put them on the air at sim time ``now_s``."""
        need = total - self.taken[side]
        if need < 0:
            raise ValueError(f"{side} side: asked for a total of {total} B but {self.taken[side]} B "
                             "were already taken")
        direction = self._dirs["to_ground" if side == "vehicle" else "to_vehicle"]
        fd = self._ptys[side].fd
        deadline = time.monotonic() + self.timeout_s
        chunks = []
        while need > 0:
            try:
                data = os.read(fd, need)
            except BlockingIOError:
                data = None
            except OSError as exc:
                if exc.errno == errno.EIO:
                    raise LinkTimeout(f"{side} radio port closed with {need} B still to come") from None
                raise
            if data:
                chunks.append(data)
                need -= len(data)
                continue
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise LinkTimeout(f"{side} radio port: {need} B announced but not written "
                                  f"within {self.timeout_s:g} s")
            select.select([fd], [], [], min(remaining, 0.5))
        self.taken[side] = total
        if chunks:
            direction.accept(b"".join(chunks), now_s)

    def deliver(self, now_s: float) -> None:
        """Write to both ports what the radio has delivered by sim time ``now_s``."""
        for name, (_, dest) in DIRECTIONS.items():
            self._dirs[name].deliver(now_s, self._ptys[dest])

    def stats(self) -> dict:
        return {d: dict(x.n, queued=x.queued()) for d, x in self._dirs.items()}

    def close(self) -> None:
        for pty in self._ptys.values():
            try:
                os.close(pty.fd)
            except OSError:
                pass
        self._cleanup()


class LockstepVideo:
    """The SITL video link in lockstep: send a frame, wait for its ack."""

    # Only a ground station that hung for minutes ends a run by this limit (one
    # that exits closes the socket); a slow one -- a loaded machine, a cold JIT
    # cache -- is waited for, so the run stays the same run.
    def __init__(self, port: int = 0, host: str = "127.0.0.1", timeout_s: float = 120.0):
        self.timeout_s = timeout_s
        self._listener = socket.create_server((host, port))
        self.port = self._listener.getsockname()[1]
        self._client: socket.socket | None = None

    def wait_client(self, timeout_s: float) -> None:
        """Block until the ground station connects (the simulation starts then)."""
        self._listener.settimeout(timeout_s)
        try:
            conn, _ = self._listener.accept()
        except socket.timeout:
            raise LinkTimeout(f"no ground station on the video port {self.port} "
                              f"within {timeout_s:g} s") from None
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client = conn

    def send(self, frame, t_sent_s: float, radio_bytes: int) -> None:
        """Send ``frame`` (delivered at sim time ``t_sent_s``, after the radio
        delivered ``radio_bytes`` to the ground station in all); its ack is
        read by :meth:`wait_ack`, so the caller may work while the ground
        station does."""
        img = np.ascontiguousarray(frame.image, dtype=np.uint8)
        t_cap_ns = int(round(frame.t_capture_s * 1e9))
        header = pack_header(int(frame.seq), int(round(frame.t_capture_s * 1e6)), t_cap_ns,
                             img.shape[1], img.shape[0], flags=LOCKSTEP, radio_bytes=radio_bytes,
                             t_sent_ns=int(round(t_sent_s * 1e9)))
        c = self._client
        c.settimeout(self.timeout_s)
        try:
            c.sendall(header)
            c.sendall(memoryview(img).cast("B"))
        except socket.timeout:
            raise LinkTimeout(f"frame {frame.seq} not taken within {self.timeout_s:g} s") from None

    def wait_ack(self, seq: int) -> int:
        """The ground station's byte count from its ack of frame ``seq``."""
        c = self._client
        c.settimeout(self.timeout_s)
        buf = b""
        try:
            while len(buf) < ACK.size:
                chunk = c.recv(ACK.size - len(buf))
                if not chunk:
                    raise LinkTimeout("the ground station closed the video link")
                buf += chunk
        except socket.timeout:
            raise LinkTimeout(f"no ack for frame {seq} within {self.timeout_s:g} s") from None
        got, n = unpack_ack(buf, "lockstep video ack")
        if got != seq & 0xFFFFFFFF:
            raise ValueError(f"lockstep video ack: for frame {got}, expected {seq}")
        return n

    def exchange(self, frame, t_sent_s: float, radio_bytes: int) -> int:
        """:meth:`send` then :meth:`wait_ack`."""
        self.send(frame, t_sent_s, radio_bytes)
        return self.wait_ack(int(frame.seq))

    def close(self) -> None:
        for s in (self._client, self._listener):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass
