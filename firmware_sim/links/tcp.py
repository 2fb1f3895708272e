"""ArduPilot-SITL-style TCP port (``firmware-sim --tcp 5760``): stock tools share the stream.

Bytes from any client go to the endpoint; everything the endpoint sends goes
to every client.  The loop is the vehicle's 100 Hz tick, so nothing here may
block or raise into it:

* at most ``max_clients`` at once: one more is told why in a line of plain
  text and closed;
* ``accept()`` failing for want of descriptors (EMFILE/ENFILE, ``ulimit -n``)
  or anything else is counted and retried on a later tick, never raised;
* a client whose socket buffer is full (it stopped reading) is dropped
  rather than allowed to stall the loop in ``sendall``.
"""
from __future__ import annotations

import errno
import socket

# Enough for a ground station, MAVProxy, a log tool and a spare; bounded so a
# connection flood cannot use up the descriptors the radio and video need.
MAX_CLIENTS = 8
REFUSAL = b"firmware-sim: too many TCP clients (limit %d); closing\n"


class TcpServer:
    def __init__(self, port: int, max_clients: int = MAX_CLIENTS, host: str = "127.0.0.1"):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, port))
        self.sock.listen(16)
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.max_clients = max_clients
        self.clients: list[socket.socket] = []
        self.counters = {"accepted": 0, "refused": 0, "accept_errors": 0, "dropped": 0}

    def _accept(self) -> None:
        for _ in range(4):                   # a few per tick: a flood waits in the backlog
            try:
                conn, _ = self.sock.accept()
            except BlockingIOError:
                return
            except OSError as exc:           # EMFILE, ENFILE, ENOBUFS, ECONNABORTED ...
                self.counters["accept_errors"] += 1
                if exc.errno in (errno.EMFILE, errno.ENFILE):
                    return                   # descriptors come back when a client leaves
                continue
            if len(self.clients) >= self.max_clients:
                self.counters["refused"] += 1
                try:
                    conn.send(REFUSAL % self.max_clients)
                except OSError:
                    pass
                conn.close()
                continue
            conn.setblocking(False)
            self.clients.append(conn)
            self.counters["accepted"] += 1

    def poll(self) -> bytes:
        """New clients, and what every client sent since the last tick."""
        self._accept()
        data = bytearray()
        for c in list(self.clients):
            try:
                chunk = c.recv(65536)
            except BlockingIOError:
                continue
            except OSError:
                self._drop(c)
                continue
            if not chunk:
                self._drop(c)
            else:
                data += chunk
        return bytes(data)

    def send(self, data: bytes) -> None:
        for c in list(self.clients):
            try:
                n = c.send(data)
            except BlockingIOError:
                n = 0
            except OSError:
                self._drop(c)
                continue
            if n < len(data):                # its buffer is full: it stopped reading
                self.counters["dropped"] += 1
                self._drop(c)

    def _drop(self, c: socket.socket) -> None:
        if c in self.clients:
            self.clients.remove(c)
        try:
            c.close()
        except OSError:
            pass

    def close(self) -> None:
        for c in self.clients:
            c.close()
        self.clients.clear()
        self.sock.close()
