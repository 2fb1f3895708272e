"""Frame sources for the ground station, all behind one interface.

``open_source(spec, camera)`` picks one from a spec string:

* ``sitl:HOST:PORT``  the emulator's video link (``firmware_sim/links/video.py``;
  the wire format is restated in :class:`SitlSource`), TCP;
* ``usb:N``, ``N`` or ``/dev/videoN``  a USB capture device through OpenCV
  (V4L2 on Linux), asked for the camera's width, height and frame rate;
* a folder  its image files in natural sort order (``frame2`` before ``frame10``);
* any other path  a video file OpenCV can read.

Every source returns :class:`Frame` objects from ``read(timeout_s)`` (None:
nothing within the timeout, or the end of a file; then ``exhausted`` is set),
has ``close()`` and a ``counters`` dict.  Every frame is checked the same way
(:meth:`FrameSource._accept`): a colour frame is converted to grey; a frame
not of the camera's width x height is an error naming both sizes; a frame
whose time is not after the previous frame's is dropped and counted
(``dropped_backwards``; a repeated time counts too, since no flow can be
computed over zero time).

Times.  ``t_host_s`` is the capture instant on the host's monotonic clock
(``time.monotonic()``), the clock telemetry is aligned to:
USB: host time at grab minus the configured ``capture_latency_s`` (the
analog link and the capture device's buffering); SITL: the emulator's own
host-clock capture stamp (same machine, same clock); file and folder:
``start_s + index / rate`` from the file's frame rate (or ``rate_hz``).
"""
from __future__ import annotations

import re
import socket
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flightmath.video_wire import HEADER as SITL_HEADER, pack_ack, unpack_header

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp")


@dataclass(frozen=True)
class Frame:
    image: np.ndarray                 # (height, width) uint8
    t_host_s: float                   # capture time, host monotonic seconds
    seq: int                          # source frame index
    t_vehicle_s: float | None = None  # capture time on the vehicle clock, when known


class FrameSource:
    """Base: subclasses implement ``_next(timeout_s) -> (image, t_host_s, seq, t_vehicle_s) | None``."""

    name = "source"

    def __init__(self, width_px: int, height_px: int):
        self.width_px, self.height_px = width_px, height_px
        self.counters = {"frames": 0, "dropped_backwards": 0, "converted_colour": 0}
        self.exhausted = False
        self._t_last: float | None = None

    def read(self, timeout_s: float | None = None) -> Frame | None:
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            remaining = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            raw = self._next(remaining)
            if raw is None:
                return None
            frame = self._accept(*raw)
            if frame is not None:
                return frame
            if deadline is not None and time.monotonic() >= deadline:
                return None

    def _accept(self, image, t_host_s, seq, t_vehicle_s=None) -> Frame | None:
        import cv2
        img = np.asarray(image)
        if img.ndim == 3 and img.shape[2] == 1:
            img = img[..., 0]
        elif img.ndim == 3:
            code = cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY
            img = cv2.cvtColor(img, code)
            self.counters["converted_colour"] += 1
        if img.dtype != np.uint8:
            raise ValueError(f"{self.name}: frame {seq} has pixel type {img.dtype}; expected 8-bit")
        if img.shape != (self.height_px, self.width_px):
            raise ValueError(f"{self.name}: frame {seq} is {img.shape[1]}x{img.shape[0]} but the "
                             f"camera is {self.width_px}x{self.height_px}")
        if self._t_last is not None and not t_host_s > self._t_last:
            self.counters["dropped_backwards"] += 1
            return None
        self._t_last = t_host_s
        self.counters["frames"] += 1
        return Frame(np.ascontiguousarray(img), float(t_host_s), int(seq), t_vehicle_s)

    def _next(self, timeout_s):
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class UsbSource(FrameSource):
    """A capture device through OpenCV: ``0`` (an index) or ``/dev/video0`` (a path)."""

    def __init__(self, device: int | str, width_px: int, height_px: int, frame_rate_hz: float,
                 capture_latency_s: float = 0.0):
        import cv2
        super().__init__(width_px, height_px)
        self.name = f"capture device {device}"
        if isinstance(device, str) and not Path(device).exists():
            raise FileNotFoundError(f"no capture device at {device}")
        self.capture_latency_s = capture_latency_s
        api = cv2.CAP_V4L2 if hasattr(cv2, "CAP_V4L2") else cv2.CAP_ANY
        self._cap = cv2.VideoCapture(device, api)
        if not self._cap.isOpened():
            self._cap.release()
            raise ValueError(f"cannot open capture device {device}")
        self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, width_px)
        self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height_px)
        self._cap.set(cv2.CAP_PROP_FPS, frame_rate_hz)
        self._cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)       # the newest frame, not a stale queue
        self._seq = 0

    def _next(self, timeout_s):
        import cv2
        if timeout_s is not None and hasattr(cv2, "CAP_PROP_READ_TIMEOUT_MSEC"):
            self._cap.set(cv2.CAP_PROP_READ_TIMEOUT_MSEC, max(1.0, timeout_s * 1e3))
        if not self._cap.grab():
            return None
        t = time.monotonic() - self.capture_latency_s
        ok, img = self._cap.retrieve()
        if not ok:
            return None
        self._seq += 1
        return img, t, self._seq - 1, None

    def close(self):
        self._cap.release()


class VideoFileSource(FrameSource):
    """Any file OpenCV can decode; frame i is at ``start_s + i / rate``."""

    def __init__(self, path: str | Path, width_px: int, height_px: int,
                 rate_hz: float | None = None, start_s: float = 0.0):
        import cv2
        super().__init__(width_px, height_px)
        self.path = Path(path)
        self.name = f"video file {self.path}"
        if not self.path.is_file():
            raise FileNotFoundError(f"video file not found: {self.path}")
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            raise ValueError(f"cannot open video file {self.path} (not a format OpenCV reads?)")
        fps = self._cap.get(cv2.CAP_PROP_FPS)
        self.rate_hz = rate_hz if rate_hz is not None else fps
        if not (self.rate_hz and np.isfinite(self.rate_hz) and self.rate_hz > 0):
            self._cap.release()
            raise ValueError(f"video file {self.path} has no frame rate; give rate_hz")
        self.start_s, self._index = start_s, 0

    def _next(self, timeout_s):
        ok, img = self._cap.read()
        if not ok:
            self.exhausted = True
            return None
        i = self._index
        self._index += 1
        return img, self.start_s + i / self.rate_hz, i, None

    def close(self):
        self._cap.release()


def _natural_key(path: Path):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", path.name)]


class FolderSource(FrameSource):
    """The image files of a folder in natural order; frame i at ``start_s + i / rate_hz``."""

    def __init__(self, folder: str | Path, width_px: int, height_px: int, rate_hz: float,
                 start_s: float = 0.0):
        super().__init__(width_px, height_px)
        self.folder = Path(folder)
        self.name = f"image folder {self.folder}"
        if not self.folder.is_dir():
            raise FileNotFoundError(f"image folder not found: {self.folder}")
        if not rate_hz > 0:
            raise ValueError(f"image folder {self.folder}: rate_hz must be > 0, got {rate_hz}")
        self.files = sorted((p for p in self.folder.iterdir()
                             if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key)
        if not self.files:
            raise ValueError(f"image folder {self.folder} holds no image files "
                             f"({', '.join(IMAGE_SUFFIXES)})")
        self.rate_hz, self.start_s, self._index = rate_hz, start_s, 0

    def _next(self, timeout_s):
        import cv2
        if self._index >= len(self.files):
            self.exhausted = True
            return None
        i = self._index
        self._index += 1
        img = cv2.imread(str(self.files[i]), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ValueError(f"image file {self.files[i]} could not be decoded")
        return img, self.start_s + i / self.rate_hz, i, None


class SitlSource(FrameSource):
    """The emulator's video stream: a TCP client of ``firmware_sim.links.video.VideoServer``.

    Per frame: a 56-byte little-endian header (``flightmath.video_wire``:
    magic ``FLVF``, version u16, header length u16, seq u32, t_vehicle_us
    i64, t_host_ns i64 (monotonic), width u16, height u16, payload length u32,
    flags u32, radio bytes u64, sent time ns i64) and the 8-bit grey pixels.
    A partial frame survives a read timeout and completes on the next call.
    Latency as received is in ``counters['last_latency_s']``.

    Lockstep frames (``firmware-sim --lockstep``) need a peer, given with
    :meth:`attach_lockstep`: before a frame is returned, ``peer.before_frame
    (radio_bytes, t_sent_s)`` (read the telemetry the radio delivered before
    it, move the clock); the next read first acknowledges the frame with
    ``peer.tx_bytes()``, which lets the simulation go on.
    """

    def __init__(self, host: str, port: int, width_px: int, height_px: int,
                 connect_timeout_s: float = 2.0):
        super().__init__(width_px, height_px)
        self.name = f"sitl stream {host}:{port}"
        try:
            self._sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        except OSError as exc:
            raise ConnectionError(f"cannot connect to the SITL video stream at {host}:{port}: "
                                  f"{exc}") from None
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2 * width_px * height_px)
        self._buf = bytearray()
        self._need = SITL_HEADER.size
        self._header: tuple | None = None
        self.counters.update(last_latency_s=float("nan"), bytes=0, seq_gaps=0)
        self._last_seq: int | None = None
        self._peer = None
        self._unacked: int | None = None

    def attach_lockstep(self, peer) -> None:
        self._peer = peer

    def ack(self) -> None:
        """Acknowledge the last lockstep frame (the next read does it anyway)."""
        if self._unacked is not None:
            self._sock.sendall(pack_ack(self._unacked, self._peer.tx_bytes()))
            self._unacked = None

    def _fill(self, deadline) -> bool:
        while len(self._buf) < self._need:
            if deadline is not None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._sock.settimeout(remaining)
            else:
                self._sock.settimeout(None)
            try:
                chunk = self._sock.recv(max(self._need - len(self._buf), 65536))
            except socket.timeout:
                return False
            if not chunk:
                self.exhausted = True
                raise ConnectionError(f"{self.name}: the emulator closed the stream")
            self._buf += chunk
            self.counters["bytes"] += len(chunk)
        return True

    def _next(self, timeout_s):
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        self.ack()
        if self._header is None:
            if not self._fill(deadline):
                return None
            head = unpack_header(bytes(self._buf[:SITL_HEADER.size]), self.name)
            del self._buf[:SITL_HEADER.size]
            self._header, self._need = head, head["payload_len"]
        if not self._fill(deadline):
            return None
        hd = self._header
        seq, t_vehicle_us, t_host_ns = hd["seq"], hd["t_vehicle_us"], hd["t_host_ns"]
        w, h, n = hd["width"], hd["height"], hd["payload_len"]
        img = np.frombuffer(bytes(self._buf[:n]), np.uint8).reshape(h, w)
        del self._buf[:n]
        self._header, self._need = None, SITL_HEADER.size
        t_host = t_host_ns * 1e-9
        if hd["lockstep"]:
            if self._peer is None:
                raise ValueError(f"{self.name}: a lockstep stream (firmware-sim --lockstep) "
                                 "needs the link to step with (attach_lockstep)")
            self._peer.before_frame(hd["radio_bytes"], hd["t_sent_ns"] * 1e-9)
            self._unacked = seq
            self.counters["last_latency_s"] = (hd["t_sent_ns"] - t_host_ns) * 1e-9
        else:
            self.counters["last_latency_s"] = time.monotonic() - t_host
        if self._last_seq is not None and seq != self._last_seq + 1:
            self.counters["seq_gaps"] += 1
        self._last_seq = seq
        return img, t_host, seq, t_vehicle_us * 1e-6

    def close(self, ack: bool = True):
        """Close the stream; a lockstep frame still unanswered is acknowledged
        unless ``ack`` is False (the simulation then stays where it is)."""
        if ack:
            try:
                self.ack()
            except OSError:
                pass
        self._sock.close()


_SITL = re.compile(r"^sitl:(?P<host>[^:]+):(?P<port>\d+)$")
_USB = re.compile(r"^(usb:)?(?P<index>\d+)$")


def open_source(spec: str, camera, *, capture_latency_s: float = 0.0, rate_hz: float | None = None,
                start_s: float = 0.0) -> FrameSource:
    """Open the frame source a spec string names (see the module docstring).

    ``camera`` supplies the expected size and frame rate (a
    ``flightmath.camera.CameraParams``); ``rate_hz`` overrides a file's
    frame rate and sets a folder's (default: the camera's).
    """
    w, h = camera.width_px, camera.height_px
    spec = str(spec).strip()
    if m := _SITL.match(spec):
        return SitlSource(m["host"], int(m["port"]), w, h)
    if m := _USB.match(spec):
        return UsbSource(int(m["index"]), w, h, camera.frame_rate_hz, capture_latency_s)
    if spec.startswith("/dev/video") or spec.startswith("usb:"):
        return UsbSource(spec.removeprefix("usb:"), w, h, camera.frame_rate_hz, capture_latency_s)
    if spec.startswith("sitl:"):
        raise ValueError(f"bad SITL stream spec {spec!r}: expected sitl:HOST:PORT")
    path = Path(spec)
    if path.is_dir():
        return FolderSource(path, w, h, rate_hz or camera.frame_rate_hz, start_s)
    return VideoFileSource(path, w, h, rate_hz, start_s)
