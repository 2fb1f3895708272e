"""Byte transports from MAVProxy-style connection strings (the lowest link layer).

Accepted strings, as pymavlink's ``mavlink_connection`` and MAVProxy's
``--master`` write them:

* ``/dev/ttyUSB0,57600`` or ``/dev/ttyUSB0`` (57600 baud): a serial port via
  pyserial (``COM3,57600`` works too);
* ``tcp:HOST:PORT``: a TCP client;
* ``udp:HOST:PORT``: listen on a UDP port; replies go to the last sender;
* ``udpout:HOST:PORT``: send to a UDP address, read what comes back.

Every transport has ``read(max_bytes, timeout_s) -> bytes`` (``b""`` after
``timeout_s`` with nothing to read), ``write(data)``, ``close()`` and
``is_open``.  Serial and TCP transports survive the device going away: a
read or write that fails (USB radio unplugged, ``SerialException`` /
``OSError``) closes the port, and the transport tries to open the same path
again every ``reopen_interval_s`` without raising; bytes written meanwhile are
dropped and counted.  ``counters`` says how often that happened.

Only opening at construction raises (``ValueError`` for a malformed string,
``OSError``/``serial.SerialException`` for a port that is not there), so a
mistyped device is reported at once instead of retried forever.
"""
from __future__ import annotations

import dataclasses
import select
import socket
import threading
import time

import serial

DEFAULT_BAUD = 57600


@dataclasses.dataclass(frozen=True)
class Endpoint:
    """A parsed connection string: ``kind`` is serial, tcp, udp or udpout."""
    kind: str
    address: str          # device path for serial, host otherwise
    number: int           # baud for serial, port otherwise


@dataclasses.dataclass
class TransportCounters:
    disconnects: int = 0          # reads/writes that failed and closed the port
    reopen_attempts: int = 0
    reopen_successes: int = 0
    bytes_dropped: int = 0        # written while the port was closed
    write_timeouts: int = 0
    bytes_written: int = 0        # handed to the device (what a lockstep peer counts)


def _port_number(text: str, s: str, *, listen: bool) -> int:
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"connection string {s!r}: port {text!r} is not an integer") from None
    low = 0 if listen else 1          # udp:HOST:0 listens on a free port (tests)
    if not low <= value < 65536:
        raise ValueError(f"connection string {s!r}: port {value} is outside {low}..65535")
    return value


def parse_connection_string(s: str) -> Endpoint:
    """Parse a MAVProxy-style connection string; ``ValueError`` names what is wrong."""
    if not isinstance(s, str) or not s.strip():
        raise ValueError(f"empty connection string {s!r}: expected e.g. /dev/ttyUSB0,57600, "
                         "tcp:HOST:PORT, udp:HOST:PORT or udpout:HOST:PORT")
    s = s.strip()
    scheme, sep, rest = s.partition(":")
    if sep and scheme.lower() in ("tcp", "udp", "udpin", "udpout"):
        kind = {"udpin": "udp"}.get(scheme.lower(), scheme.lower())
        host, sep2, port = rest.rpartition(":")
        if not sep2 or not port:
            raise ValueError(f"connection string {s!r}: {scheme}: needs HOST:PORT, e.g. "
                             f"{scheme}:127.0.0.1:5760")
        if not host:
            if kind == "udp":
                host = "0.0.0.0"
            else:
                raise ValueError(f"connection string {s!r}: {scheme}: needs a host before the port")
        return Endpoint(kind, host, _port_number(port, s, listen=(kind == "udp")))
    if sep and scheme.lower() in ("tcpin", "serial", "file", "mcast", "ws", "wss", "wsserver"):
        raise ValueError(f"connection string {s!r}: scheme {scheme!r} is not supported here; "
                         "use a serial device, tcp:, udp: or udpout:")
    # A serial device: PATH or PATH,BAUD (a bare 'host:port' is refused: ambiguous).
    path, sep, baud_text = s.partition(",")
    path = path.strip()
    if not path:
        raise ValueError(f"connection string {s!r}: no serial device before the comma")
    if ":" in path and not path.startswith("/") and not (len(path) > 1 and path[1] == ":"):
        raise ValueError(f"connection string {s!r}: unknown scheme {scheme!r}; expected a serial "
                         "device, tcp:HOST:PORT, udp:HOST:PORT or udpout:HOST:PORT")
    if not sep:
        return Endpoint("serial", path, DEFAULT_BAUD)
    try:
        baud = int(baud_text)
    except ValueError:
        raise ValueError(f"connection string {s!r}: baud {baud_text!r} is not an integer") from None
    if baud <= 0:
        raise ValueError(f"connection string {s!r}: baud must be positive, got {baud}")
    return Endpoint("serial", path, baud)


class _ReopeningTransport:
    """Shared reopen logic: a failed port is closed and reopened on a schedule."""

    def __init__(self, reopen_interval_s: float, clock):
        self.reopen_interval_s = reopen_interval_s
        self._clock = clock
        self._lock = threading.Lock()
        self._handle = None
        self._closed = False
        self._next_attempt = 0.0
        self.counters = TransportCounters()
        self._handle = self._open()          # the first open raises to the caller

    # subclasses: _open() -> handle, _close_handle(h), _read(h, n, timeout), _write(h, data)

    @property
    def is_open(self) -> bool:
        return self._handle is not None and not self._closed

    def _current(self):
        """The open handle, reopening when due; None while the device is away."""
        with self._lock:
            if self._closed or self._handle is not None:
                return self._handle
            now = self._clock()
            if now < self._next_attempt:
                return None
            self.counters.reopen_attempts += 1
            try:
                self._handle = self._open()
            except (OSError, serial.SerialException, ValueError):
                self._next_attempt = now + self.reopen_interval_s
                return None
            self.counters.reopen_successes += 1
            return self._handle

    def _fail(self, handle) -> None:
        with self._lock:
            if self._handle is handle and handle is not None:
                self._handle = None
                self.counters.disconnects += 1
                self._next_attempt = self._clock() + self.reopen_interval_s
                try:
                    self._close_handle(handle)
                except (OSError, serial.SerialException):
                    pass

    def read(self, max_bytes: int, timeout_s: float) -> bytes:
        """Up to ``max_bytes`` bytes; waits at most about ``timeout_s`` for the first."""
        deadline = self._clock() + timeout_s
        while True:
            handle = self._current()
            if self._closed:
                return b""
            if handle is not None:
                try:
                    return self._read(handle, max_bytes, max(0.0, deadline - self._clock()))
                except (OSError, serial.SerialException):
                    self._fail(handle)
            remaining = deadline - self._clock()
            if remaining <= 0:
                return b""
            with self._lock:
                wait = max(0.0, self._next_attempt - self._clock())
            time.sleep(min(remaining, max(wait, 0.005)))

    def write(self, data: bytes) -> None:
        """Send ``data``; dropped (and counted) while the device is away."""
        handle = self._current()
        if handle is None:
            self.counters.bytes_dropped += len(data)
            return
        try:
            self._write(handle, data)
            self.counters.bytes_written += len(data)
        except serial.SerialTimeoutException:
            self.counters.write_timeouts += 1
            self.counters.bytes_dropped += len(data)
        except (OSError, serial.SerialException):
            self.counters.bytes_dropped += len(data)
            self._fail(handle)

    def close(self) -> None:
        with self._lock:
            self._closed = True
            handle, self._handle = self._handle, None
        if handle is not None:
            try:
                self._close_handle(handle)
            except (OSError, serial.SerialException):
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class SerialTransport(_ReopeningTransport):
    """A serial port (radio, USB adapter, or a pseudo-terminal in SITL)."""

    def __init__(self, path: str, baud: int = DEFAULT_BAUD, *, reopen_interval_s: float = 0.5,
                 write_timeout_s: float = 1.0, clock=time.monotonic):
        self.path, self.baud, self.write_timeout_s = path, baud, write_timeout_s
        self._port_timeout = None
        super().__init__(reopen_interval_s, clock)

    def _open(self):
        port = serial.Serial(self.path, self.baud, timeout=0.0, write_timeout=self.write_timeout_s)
        self._port_timeout = 0.0
        return port

    def _close_handle(self, port) -> None:
        port.close()

    def _read(self, port, max_bytes, timeout_s):
        # pyserial reconfigures the tty whenever its timeout changes: change it only when needed.
        timeout_s = round(timeout_s, 3)
        if self._port_timeout != timeout_s:
            port.timeout = timeout_s
            self._port_timeout = timeout_s
        first = port.read(1)
        if not first:
            return b""
        waiting = min(port.in_waiting, max_bytes - 1)
        # bytes already waiting come back at once, whatever the timeout
        return first + port.read(waiting) if waiting > 0 else first

    def _write(self, port, data):
        port.write(data)


class TcpTransport(_ReopeningTransport):
    """A TCP client (e.g. SITL on tcp:127.0.0.1:5760); reconnects like a serial port."""

    def __init__(self, host: str, port: int, *, reopen_interval_s: float = 0.5,
                 connect_timeout_s: float = 2.0, clock=time.monotonic):
        self.host, self.port, self.connect_timeout_s = host, port, connect_timeout_s
        super().__init__(reopen_interval_s, clock)

    def _open(self):
        sock = socket.create_connection((self.host, self.port), timeout=self.connect_timeout_s)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(None)
        return sock

    def _close_handle(self, sock) -> None:
        sock.close()

    def _read(self, sock, max_bytes, timeout_s):
        ready, _, _ = select.select([sock], [], [], timeout_s)
        if not ready:
            return b""
        data = sock.recv(max_bytes)
        if not data:
            raise ConnectionResetError(f"tcp:{self.host}:{self.port}: peer closed the connection")
        return data

    def _write(self, sock, data):
        sock.sendall(data)


class UdpTransport:
    """``udp:`` listens on HOST:PORT; ``udpout:`` sends to HOST:PORT.

    A listening transport answers the address it last heard from (as MAVProxy
    does) and drops writes until something has been heard.
    """

    def __init__(self, host: str, port: int, *, listen: bool):
        self.counters = TransportCounters()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if listen:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._sock.bind((host, port))
            self._peer = None
        else:
            self._peer = (socket.gethostbyname(host), port)
        self._listen = listen
        self._closed = False
        self._leftover = b""

    @property
    def is_open(self) -> bool:
        return not self._closed

    @property
    def local_address(self):
        return self._sock.getsockname()

    def read(self, max_bytes: int, timeout_s: float) -> bytes:
        if self._closed:
            return b""
        if self._leftover:      # the rest of a datagram longer than max_bytes
            data, self._leftover = self._leftover[:max_bytes], self._leftover[max_bytes:]
            return data
        try:
            ready, _, _ = select.select([self._sock], [], [], timeout_s)
            if not ready:
                return b""
            data, addr = self._sock.recvfrom(65535)
        except OSError:  # e.g. ICMP port unreachable reported on a udpout socket
            return b""
        if self._listen:
            self._peer = addr
        data = self._leftover + data
        self._leftover = data[max_bytes:]
        return data[:max_bytes]

    def write(self, data: bytes) -> None:
        if self._closed or self._peer is None:
            self.counters.bytes_dropped += len(data)
            return
        try:
            self._sock.sendto(data, self._peer)
        except OSError:
            self.counters.bytes_dropped += len(data)

    def close(self) -> None:
        self._closed = True
        self._sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def open_transport(connection_string: str, *, reopen_interval_s: float = 0.5,
                   clock=time.monotonic):
    """Open the transport a connection string names (see the module docstring)."""
    ep = parse_connection_string(connection_string)
    if ep.kind == "serial":
        return SerialTransport(ep.address, ep.number, reopen_interval_s=reopen_interval_s,
                               clock=clock)
    if ep.kind == "tcp":
        return TcpTransport(ep.address, ep.number, reopen_interval_s=reopen_interval_s, clock=clock)
    return UdpTransport(ep.address, ep.number, listen=(ep.kind == "udp"))
