"""How the emulator's one loop (:mod:`firmware_sim.emulator`) meets the outside world.

The loop is the same in both cases -- bytes in, world + firmware tick, bytes
out, truth, camera -- and a pacing policy decides where the bytes come from,
where frames go and what "the next tick" waits for:

* :class:`RealTimePacing` -- the wall clock.  The UART is a pyserial port on
  the emulated XBee pair (a bridge thread moves bytes when the wall clock
  says so) or a real serial device; ``--tcp`` adds stock tools; frames go to
  the SITL video server, which delays them by the video latency itself.  The
  :class:`~flightmath.clock.RealTimeClock` inside the SITL sleeps to each
  tick's deadline and counts the late ones.
* :class:`LockstepPacing` -- the ground station.  The same pty pair and radio
  model, on the simulation clock (:mod:`firmware_sim.links.lockstep`): every
  hand-over is counted in bytes, and the simulation waits for the ground
  station's answer to each frame.  Nothing here decides by the wall clock;
  the wall-clock limits only end a run whose peer has died.

Both count the same things for the summary; ``waited_s`` is the time a tick
spent waiting for the other side (lockstep) so the emulator's own work per
tick can be measured apart from it.
"""
from __future__ import annotations

import os
import time
from collections import deque

import serial

from .links.lockstep import LinkTimeout, LockstepRadio, LockstepVideo
from .links.radio import RadioLink, RadioParams


def open_uart(path: str, baud: int, retries: int = 50) -> serial.Serial:
    for attempt in range(retries):
        try:
            return serial.Serial(path, baudrate=baud, timeout=0, write_timeout=0)
        except serial.SerialException:
            if attempt == retries - 1:
                raise
            time.sleep(0.1)
    raise AssertionError("unreachable")


def radio_params(args) -> RadioParams:
    return RadioParams(baud=args.baud, latency_s=args.latency_ms / 1000.0,
                       loss_prob=args.byte_loss, flip_prob=args.bit_flip)


class RealTimePacing:
    lockstep = False

    def __init__(self, args, video_port: int | None):
        self.link = None
        if args.serial:
            dev, _, baud = args.serial.partition(",")
            self.uart = open_uart(dev, int(baud or 57600))
            self.port_lines = [("link", dev)]
        else:
            self.link = RadioLink(radio_params(args), seed=args.seed)
            self.uart = open_uart(self.link.vehicle_port, args.baud)
            self.port_lines = [("link", os.path.realpath(self.link.ground_port)),
                               ("link-stable", self.link.ground_port)]
        self.tcp = None
        if args.tcp is not None:
            from .links.tcp import TcpServer
            self.tcp = TcpServer(args.tcp)
            self.port_lines.append(("tcp", f"127.0.0.1:{self.tcp.port}"))
        self.video = None
        if video_port is not None:
            from .links.video import VideoServer
            self.video = VideoServer(port=video_port, latency_s=args.video_latency_ms / 1000.0)
            self.port_lines.append(("video", f"127.0.0.1:{self.video.port}"))
        self.uart_ok = True
        self.waited_s = 0.0
        self.frames = 0

    def start(self, sitl) -> None:
        sitl.clock.restart()               # deadlines from now, not from before the warm-up

    def receive(self, now_s: float) -> bytes:
        rx = b""
        if self.uart_ok:
            try:
                n = self.uart.in_waiting
                rx = self.uart.read(n) if n else b""
            except (serial.SerialException, OSError):
                self.uart_ok = False       # the radio went away; keep flying, retry below
        if self.tcp is not None:
            rx += self.tcp.poll()
        return rx

    def transmit(self, tx: bytes, now_s: float) -> None:
        if self.uart_ok:
            try:
                self.uart.write(tx)
            except (serial.SerialException, OSError):
                self.uart_ok = False
        if self.tcp is not None:
            self.tcp.send(tx)

    def frame(self, frame, now_s: float, t_host_ns: int | None = None) -> None:
        if self.video is not None:
            self.video.send(frame, t_host_ns=t_host_ns)
            self.frames += 1

    def end_of_tick(self, tick: int, now_s: float) -> None:
        if not self.uart_ok and tick % 50 == 0:
            try:
                self.uart.close()
                self.uart.open()
                self.uart_ok = True
            except (serial.SerialException, OSError):
                pass

    def stats(self) -> dict:
        out = {}
        if self.link is not None:
            out["radio"] = self.link.stats()
        if self.tcp is not None:
            out["tcp"] = dict(self.tcp.counters, clients=len(self.tcp.clients))
        if self.video is not None:
            out["video"] = dict(self.video.counters)
        return out

    def close(self) -> None:
        for closer in (self.link and self.link.close, self.uart.close,
                       self.tcp and self.tcp.close, self.video and self.video.close):
            if closer:
                try:
                    closer()
                except OSError:
                    pass


class LockstepPacing:
    """Module docstring; per tick at sim time ``t``: the radio delivers what is
    due by ``t`` and the UART reads exactly those bytes; what the firmware
    wrote goes on the air at ``t + dt``; a frame whose video latency has
    passed is sent with the count of radio bytes delivered to the ground
    station, and its ack says how many bytes the ground station wrote, which
    go on the air ``compute_s`` later (its processing time, a parameter here
    because in lockstep it takes no simulated time)."""
    lockstep = True

    def __init__(self, args, video_port: int | None, connect_timeout_s: float = 60.0):
        if args.serial or args.tcp is not None:
            raise SystemExit("firmware-sim: --lockstep runs on the emulated radio only "
                             "(not with --serial or --tcp)")
        if video_port is None:
            raise SystemExit("firmware-sim: --lockstep needs --video PORT (frames carry the lockstep)")
        self.radio = LockstepRadio(radio_params(args), seed=args.seed)
        self.uart = open_uart(self.radio.vehicle_port, args.baud)
        self.uart.timeout = 0.05
        self.video = LockstepVideo(video_port)
        self.video_latency_s = args.video_latency_ms / 1000.0
        self.compute_s = args.compute_ms / 1000.0
        self.connect_timeout_s = connect_timeout_s
        self.port_lines = [("link", os.path.realpath(self.radio.ground_port)),
                           ("link-stable", self.radio.ground_port),
                           ("video", f"127.0.0.1:{self.video.port}")]
        self._pending: deque = deque()     # (due sim time, frame)
        self._fed = self._written = 0
        self._unacked: tuple[int, float] | None = None   # (seq, when its answer goes on air)
        self.frames = 0
        self.waited_s = 0.0

    def start(self, sitl) -> None:
        # The simulation starts when the ground station connects to the video
        # port (after opening its radio port), so two runs with a seed are one run.
        self.video.wait_client(timeout_s=self.connect_timeout_s)
        self.radio.attach()

    def receive(self, now_s: float) -> bytes:
        self._collect()
        self.radio.deliver(now_s)
        due = self.radio.delivered("to_vehicle")
        t0 = time.perf_counter()
        rx = self._read_exact(due - self._fed)
        self.waited_s += time.perf_counter() - t0
        self._fed = due
        return rx

    def _read_exact(self, n: int) -> bytes:
        """``n`` bytes from the UART (the radio has written them to the pty already)."""
        out = bytearray()
        deadline = time.monotonic() + self.radio.timeout_s
        while len(out) < n:
            chunk = self.uart.read(n - len(out))
            if chunk:
                out += chunk
            elif time.monotonic() > deadline:
                raise LinkTimeout(f"vehicle UART: {n - len(out)} of {n} delivered bytes never arrived")
        return bytes(out)

    def transmit(self, tx: bytes, now_s: float) -> None:
        self.uart.write(tx)
        self.uart.flush()
        self._written += len(tx)
        t0 = time.perf_counter()
        self.radio.take("vehicle", self._written, now_s)
        self.waited_s += time.perf_counter() - t0

    def frame(self, frame, now_s: float) -> None:
        self._pending.append((frame.t_capture_s + self.video_latency_s, frame))
        self._send_due(now_s)              # zero video latency: due in its own tick

    def end_of_tick(self, tick: int, now_s: float) -> None:
        self._send_due(now_s)

    def _send_due(self, now_s: float) -> None:
        while self._pending and self._pending[0][0] <= now_s + 1e-9:
            _, frame = self._pending.popleft()
            self._collect()
            self.radio.deliver(now_s)
            self.video.send(frame, now_s, self.radio.delivered("to_ground"))
            self._unacked = (int(frame.seq), now_s + self.compute_s)
            self.frames += 1

    def _collect(self) -> None:
        """Wait for the ack of the frame sent last and put the ground station's
        bytes on the air at the frame's time plus ``compute_s``.  Called before
        the radio next moves a byte (the next tick's ``receive``, or the next
        frame), so the bytes are on the air before anything later is delivered
        and the ground station never sees telemetry past the count its frame
        announced: the run is the one a blocking exchange would give."""
        if self._unacked is None:
            return
        seq, on_air_s = self._unacked
        t0 = time.perf_counter()
        ground_total = self.video.wait_ack(seq)
        self.radio.take("ground", ground_total, on_air_s)
        self.waited_s += time.perf_counter() - t0
        self._unacked = None

    def stats(self) -> dict:
        return {"radio": self.radio.stats()}

    def close(self) -> None:
        for closer in (self.uart.close, self.radio.close, self.video.close):
            try:
                closer()
            except OSError:
                pass


def make_pacing(args, video_port: int | None):
    return LockstepPacing(args, video_port) if args.lockstep else RealTimePacing(args, video_port)
