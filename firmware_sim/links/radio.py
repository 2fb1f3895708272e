"""The emulated radio link: two pseudo-terminals bridged like a pair of XBee radios.

Each side gets a pty pair.  The bridge owns both *masters*; the firmware
emulator and the ground station open the *slaves* with pyserial exactly as
they open ``/dev/ttyUSB0`` on hardware (``serial.Serial(link.ground_port,
57600, timeout=...)``).  Slaves are set raw (no echo, no line discipline, no
CR/LF translation; pyserial sets the same again), so MAVLink passes byte-exact.

Ports.  ``vehicle_port`` and ``ground_port`` are stable symlinks in a private
temporary directory pointing at the current ``/dev/pts/N``, because a pty
slave cannot be recreated under the same name.  ``unplug(side)`` is a USB
unplug: the bridge closes that side's master (a pyserial reader or writer
still holding the slave gets ``SerialException``: EOF/EIO) and removes the
symlink (opening the path fails, as for a vanished ``/dev/ttyUSB0``).
``replug(side)`` creates a fresh pty pair and re-points the symlink, so the
application reopens the *same path* and traffic flows again.

Radio model, per direction (``to_ground``, ``to_vehicle``).  The bridge reads
whatever the sender writes at once (so the writer never blocks, like a UART
with flow control ignored) and stamps each byte: departure = max(arrival,
previous departure + 10/baud) (8N1), delivery = departure + latency.  Bytes
not yet departed sit in a radio buffer of ``buffer_bytes``; what does not fit
is dropped (``lost_overflow``).  A byte whose departure falls in a dropout
window is lost (``lost_dropout``); otherwise it is lost with ``loss_prob``
(``lost_random``) or delivered with one random bit flipped with ``flip_prob``
(``flipped``, also counted in ``bytes_out``).  Lost bytes still use air time.
A byte due for a side whose slave nobody has open (detected by POLLHUP on
the master; re-checked every 20 ms) is dropped (``lost_unplugged``), and the
pty's stale queue is flushed, as a closed USB port discards what arrives.
Bytes the receiving application does not read fast enough to fit the pty's
queue (~18 kB on Linux) are dropped (``lost_rx_full``).  ``queued`` is what is
accepted but not delivered yet, so ``bytes_in`` = ``bytes_out`` + all
``lost_*`` + ``queued``.  Random fates come from one
``numpy.random.Generator`` per direction spawned from ``seed``: byte *i* of a
direction always gets the same two uniforms, however reads are chunked.

One thread runs a poll() loop that sleeps until data arrives or the next
byte is due (at least 2 ms apart while backlogged), so the idle cost is nil.
"""
from __future__ import annotations

import errno
import math
import os
import select
import shutil
import tempfile
import termios
import threading
import time
import weakref
from collections import deque
from dataclasses import dataclass

import numpy as np

from flightmath.params import ConfigError, spec

SIDES = ("vehicle", "ground")
DIRECTIONS = {"to_ground": ("vehicle", "ground"), "to_vehicle": ("ground", "vehicle")}
COUNTERS = ("bytes_in", "bytes_out", "lost_random", "flipped", "lost_dropout",
            "lost_overflow", "lost_unplugged", "lost_rx_full")
TICK_S = 0.002          # shortest sleep while bytes are backlogged
RECHECK_S = 0.02        # how often a side without a reader is probed
HISTORY_S = 10.0        # delivery history kept for throughput()
_HUP = select.POLLHUP | select.POLLERR | select.POLLNVAL


@dataclass(frozen=True)
class RadioParams:
    baud: int = spec(57600, ge=1200, le=1_000_000, unit="baud", doc="8N1: baud/10 bytes/s")
    buffer_bytes: int = spec(4096, ge=1, le=1 << 20, unit="B",
                             doc="radio serial buffer per direction; overflow is dropped")
    latency_s: float = spec(0.0, ge=0.0, le=10.0, unit="s", doc="added to every byte")
    loss_prob: float = spec(0.0, ge=0.0, le=1.0, doc="probability a byte is lost")
    flip_prob: float = spec(0.0, ge=0.0, le=1.0, doc="probability a byte has one bit flipped")
    dropout_period_s: float = spec(0.0, ge=0.0, le=1e6, unit="s",
                                   doc="0: none; else up period-length, down length, repeat")
    dropout_length_s: float = spec(0.0, ge=0.0, le=1e6, unit="s")
    dropout_windows_s: tuple[float, ...] = spec((), ge=0.0, le=1e6, unit="s",
                                                doc="flat start, end pairs from bridge start")

    def __post_init__(self):
        if self.dropout_period_s > 0 and self.dropout_length_s >= self.dropout_period_s:
            raise ConfigError("", "dropout_length_s", "must be shorter than dropout_period_s")
        w = self.dropout_windows_s
        if len(w) % 2:
            raise ConfigError("", "dropout_windows_s", "expected start, end pairs (even length)")
        for i in range(0, len(w), 2):
            if not w[i] < w[i + 1]:
                raise ConfigError("", f"dropout_windows_s[{i + 1}]", "a window must end after it starts")


def _make_raw(fd: int) -> None:
    """cfmakeraw(3) on a tty fd."""
    a = termios.tcgetattr(fd)
    a[0] &= ~(termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP | termios.INLCR
              | termios.IGNCR | termios.ICRNL | termios.IXON | termios.IXOFF | termios.INPCK)
    a[1] &= ~termios.OPOST
    a[2] = (a[2] & ~(termios.CSIZE | termios.PARENB)) | termios.CS8 | termios.CREAD | termios.CLOCAL
    a[3] &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
    a[6][termios.VMIN], a[6][termios.VTIME] = 1, 0
    termios.tcsetattr(fd, termios.TCSANOW, a)


class _Pty:
    """One emulated USB serial port: a pty master and a symlink to its slave."""

    def __init__(self, link_path: str):
        self.fd, slave = os.openpty()
        _make_raw(slave)
        self.slave_name = os.ttyname(slave)
        os.close(slave)  # until the application opens it, the master sees POLLHUP
        os.set_blocking(self.fd, False)
        self.attached, self.next_check = False, 0.0
        self.probe = select.poll()
        self.probe.register(self.fd, select.POLLIN)
        tmp = link_path + ".new"
        os.symlink(self.slave_name, tmp)
        os.replace(tmp, link_path)


class _Direction:
    def __init__(self, params: RadioParams, rng: np.random.Generator, t0: float):
        self.p, self.rng, self.t0 = params, rng, t0
        self.byte_s = 10.0 / params.baud
        self.last_dep = -math.inf
        self.queue: deque = deque()        # [delivery times, bytes, index of next]
        self.history: deque = deque()      # (time, bytes delivered)
        self.n = dict.fromkeys(COUNTERS, 0)

    def _dead(self, t: np.ndarray) -> np.ndarray:
        dead = np.zeros(t.shape, bool)
        w = self.p.dropout_windows_s
        for a, b in zip(w[0::2], w[1::2]):
            dead |= (t >= a) & (t < b)
        if self.p.dropout_period_s > 0:
            period = self.p.dropout_period_s
            dead |= np.mod(t, period) >= period - self.p.dropout_length_s
        return dead

    def accept(self, data: bytes, now: float) -> None:
        n, p, n_ = len(data), self.p, self.n
        n_["bytes_in"] += n
        backlog = 0 if self.last_dep <= now else math.ceil((self.last_dep - now) / self.byte_s)
        take = max(0, min(n, p.buffer_bytes - backlog))
        n_["lost_overflow"] += n - take
        if take == 0:
            return
        dep = max(now, self.last_dep + self.byte_s) + self.byte_s * np.arange(take)
        self.last_dep = float(dep[-1])
        arr = np.frombuffer(data, np.uint8, take).copy()
        keep = ~self._dead(dep - self.t0)
        n_["lost_dropout"] += take - int(keep.sum())
        if p.loss_prob > 0 or p.flip_prob > 0:
            u = self.rng.random((take, 2))
            lost = keep & (u[:, 0] < p.loss_prob)
            keep &= ~lost
            n_["lost_random"] += int(lost.sum())
            flip = keep & (u[:, 1] < p.flip_prob)
            if flip.any():
                bits = np.minimum((u[flip, 1] / p.flip_prob * 8).astype(np.uint8), 7)
                arr[flip] ^= np.left_shift(np.uint8(1), bits).astype(np.uint8)
                n_["flipped"] += int(flip.sum())
        if keep.any():
            self.queue.append([dep[keep] + p.latency_s, arr[keep].tobytes(), 0])

    def next_due(self) -> float:
        if not self.queue:
            return math.inf
        times, _, i = self.queue[0]
        return float(times[i])

    def deliver(self, now: float, dest: _Pty | None) -> bool:
        """Write what is due; returns False if the destination turned out to be gone."""
        out = []
        while self.queue:
            head = self.queue[0]
            k = int(np.searchsorted(head[0], now, side="right"))
            if k > head[2]:
                out.append(head[1][head[2]:k])
            if k < len(head[0]):
                head[2] = k
                break
            self.queue.popleft()
        if not out:
            return True
        buf = b"".join(out)
        if dest is None or not dest.attached:
            self.n["lost_unplugged"] += len(buf)
            return True
        ok, written = True, 0
        try:
            written = os.write(dest.fd, buf)
        except BlockingIOError:
            pass
        except OSError:  # EIO: the reader closed since the last poll
            ok = False
        if ok:
            self.n["bytes_out"] += written
            self.n["lost_rx_full"] += len(buf) - written
        else:
            self.n["lost_unplugged"] += len(buf)
        self.history.append((now, written))
        while self.history and self.history[0][0] < now - HISTORY_S:
            self.history.popleft()
        return ok

    def queued(self) -> int:
        return sum(len(c[1]) - c[2] for c in self.queue)


class PtyPair:
    """The two emulated USB ports with the radio model between them, whatever
    moves the bytes: :class:`RadioLink` (a thread, wall clock) or
    ``firmware_sim.links.lockstep.LockstepRadio`` (the simulation loop)."""

    def __init__(self, params: RadioParams | None, seed: int, t0: float):
        self.params = params or RadioParams()
        self._dir = tempfile.mkdtemp(prefix="radio-")
        # removes the symlinks at interpreter exit even if close() was never called
        self._cleanup = weakref.finalize(self, shutil.rmtree, self._dir, True)
        self._paths = {s: os.path.join(self._dir, s) for s in SIDES}
        self._ptys: dict[str, _Pty | None] = {s: _Pty(self._paths[s]) for s in SIDES}
        self.t0 = t0
        # byte i of a direction always gets the same fate, however the bytes are moved
        rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2)]
        self._dirs = {d: _Direction(self.params, r, t0) for d, r in zip(DIRECTIONS, rngs)}

    @property
    def vehicle_port(self) -> str:
        return self._paths["vehicle"]

    @property
    def ground_port(self) -> str:
        return self._paths["ground"]


class RadioLink(PtyPair):
    """Two ptys bridged like a pair of XBee radios; see the module docstring."""

    def __init__(self, params: RadioParams | None = None, seed: int = 0):
        super().__init__(params, seed, time.monotonic())
        self._lock = threading.Lock()
        self._commands: list = []
        self._stop = False
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        self._poll = select.poll()
        self._poll.register(self._wake_r, select.POLLIN)
        self._fd_side: dict[int, str] = {}
        self._thread = threading.Thread(target=self._run, name="radio-bridge", daemon=True)
        self._thread.start()

    # -- public API -------------------------------------------------------------------
    def elapsed(self) -> float:
        """Seconds since bridge start (the clock dropout windows use)."""
        return time.monotonic() - self.t0

    def is_open(self, side: str) -> bool:
        """True if the side is plugged in and an application has its port open."""
        with self._lock:
            pty = self._ptys[side]
            return pty is not None and pty.attached

    def stats(self) -> dict:
        with self._lock:
            return {d: dict(x.n, queued=x.queued()) for d, x in self._dirs.items()}

    def throughput(self, direction: str, window_s: float = 1.0) -> float:
        """Bytes per second delivered in ``direction`` over the last ``window_s`` (<= 10 s)."""
        start = time.monotonic() - window_s
        with self._lock:
            n = sum(k for t, k in self._dirs[direction].history if t >= start)
        return n / window_s

    def unplug(self, side: str) -> None:
        self._command(self._do_unplug, side)

    def replug(self, side: str) -> None:
        self._command(self._do_replug, side)

    def unplug_ground(self) -> None:
        self.unplug("ground")

    def replug_ground(self) -> None:
        self.replug("ground")

    def close(self) -> None:
        if self._stop:
            return
        self._stop = True
        os.write(self._wake_w, b"x")
        self._thread.join(timeout=5)
        for side in SIDES:
            self._do_unplug(side)
        os.close(self._wake_r)
        os.close(self._wake_w)
        self._cleanup()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- bridge thread ----------------------------------------------------------------
    def _command(self, fn, side: str) -> None:
        if side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}, got {side!r}")
        if self._stop:
            raise RuntimeError("the radio link is closed")
        done = threading.Event()
        with self._lock:
            self._commands.append((fn, side, done))
        os.write(self._wake_w, b"x")
        if not done.wait(5):
            raise RuntimeError("radio bridge thread is not responding")

    def _do_unplug(self, side: str) -> None:
        pty = self._ptys[side]
        if pty is None:
            return
        self._detach(side)
        os.close(pty.fd)
        self._ptys[side] = None
        try:
            os.unlink(self._paths[side])
        except FileNotFoundError:
            pass

    def _do_replug(self, side: str) -> None:
        if self._ptys[side] is None:
            self._ptys[side] = _Pty(self._paths[side])

    def _detach(self, side: str) -> None:
        pty = self._ptys[side]
        if pty is not None and pty.attached:
            self._poll.unregister(pty.fd)
            del self._fd_side[pty.fd]
            pty.attached, pty.next_check = False, time.monotonic() + RECHECK_S
            try:
                termios.tcflush(pty.fd, termios.TCIOFLUSH)  # a closed port keeps nothing
            except termios.error:
                pass

    def _probe(self, side: str, now: float) -> None:
        pty = self._ptys[side]
        if any(ev & _HUP for _, ev in pty.probe.poll(0)):
            pty.next_check = now + RECHECK_S
        else:
            pty.attached = True
            self._fd_side[pty.fd] = side
            self._poll.register(pty.fd, select.POLLIN)

    def _read(self, side: str, now: float) -> bool:
        """Drain a master into the radio; False if its slave has been closed."""
        d = self._dirs["to_ground" if side == "vehicle" else "to_vehicle"]
        fd = self._ptys[side].fd
        for _ in range(16):  # bounded, so a flooding writer cannot starve the other side
            try:
                data = os.read(fd, 65536)
            except BlockingIOError:
                return True
            except OSError as exc:
                if exc.errno == errno.EIO:
                    return False
                raise
            if not data:
                return False
            d.accept(data, now)
        return True

    def _timeout_ms(self, now: float) -> float | None:
        due = min(d.next_due() for d in self._dirs.values())
        if due < math.inf:
            due = max(due, now + TICK_S)
        for pty in self._ptys.values():
            if pty is not None and not pty.attached:
                due = min(due, pty.next_check)
        return None if due == math.inf else max(0.0, (due - now) * 1000.0)

    def _run(self) -> None:
        now = time.monotonic()
        while not self._stop:
            with self._lock:
                timeout = self._timeout_ms(now)
            events = self._poll.poll(timeout)
            now = time.monotonic()
            with self._lock:
                for fd, ev in events:
                    if fd == self._wake_r:
                        while True:
                            try:
                                if not os.read(fd, 4096):
                                    break
                            except BlockingIOError:
                                break
                        continue
                    side = self._fd_side.get(fd)
                    if side is None:
                        continue
                    alive = self._read(side, now) if ev & select.POLLIN else True
                    if not alive or ev & _HUP:
                        self._detach(side)
                for fn, side, done in self._commands:
                    fn(side)
                    done.set()
                self._commands.clear()
                for side, pty in self._ptys.items():
                    if pty is not None and not pty.attached and now >= pty.next_check:
                        self._probe(side, now)
                for name, (_, dest) in DIRECTIONS.items():
                    if not self._dirs[name].deliver(now, self._ptys[dest]):
                        self._detach(dest)
