"""``firmware-sim --tcp``: bounded clients, and no descriptor shortage can take it down (issue 11, item 7).

Before: ``ulimit -n 40`` and 27 connections crashed the emulator with an
unhandled ``accept()`` ``OSError: Too many open files``.
"""
from __future__ import annotations

import resource
import socket
import sys
import time

import pytest

from flightmath.mavlink_codec import make_codec
from firmware_sim.links.tcp import MAX_CLIENTS, TcpServer
from groundstation.sitl import Emulator

pytestmark = pytest.mark.slow


def _limit_descriptors():
    resource.setrlimit(resource.RLIMIT_NOFILE, (40, 40))


def _heartbeats(sock: socket.socket, wait_s: float) -> int:
    codec = make_codec(255, 190)
    sock.settimeout(0.2)
    n, deadline = 0, time.monotonic() + wait_s
    while time.monotonic() < deadline:
        try:
            data = sock.recv(65536)
        except socket.timeout:
            continue
        if not data:
            break
        n += sum(m.get_type() == "HEARTBEAT" for m in codec.parse_buffer(data) or [])
    return n


def test_a_connection_flood_under_a_descriptor_limit_is_refused_not_fatal():
    em = Emulator([sys.executable, "-m", "firmware_sim.cli", "--tcp", "0"],
                  preexec=_limit_descriptors)
    proc = em.proc
    socks = []
    try:
        port = int(em.wait_ready()["tcp"].rsplit(":", 1)[1])
        first = socket.create_connection(("127.0.0.1", port))
        for _ in range(40):                    # far past both the client limit and ulimit -n
            socks.append(socket.create_connection(("127.0.0.1", port)))
        time.sleep(1.0)
        assert proc.poll() is None, em.tail()
        assert _heartbeats(first, 2.5) >= 2    # the first client is still served at 1 Hz
        refused = 0
        for s in socks:
            s.settimeout(0.5)
            try:
                if b"too many TCP clients" in s.recv(200):
                    refused += 1
            except (socket.timeout, ConnectionResetError):
                pass
        assert refused >= 40 - MAX_CLIENTS - 12   # the rest wait in the backlog or lacked an fd
        for s in socks:
            s.close()
        socks.clear()
        time.sleep(0.5)
        late = socket.create_connection(("127.0.0.1", port))   # room again once they leave
        assert _heartbeats(late, 2.5) >= 1
        late.close()
        first.close()
        assert proc.poll() is None
    finally:
        for s in socks:
            s.close()
        em.stop(10.0)


def test_a_client_that_stops_reading_is_dropped_not_waited_for():
    server = TcpServer(0)
    try:
        stuck = socket.create_connection(("127.0.0.1", server.port))
        stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        server.poll()
        assert len(server.clients) == 1
        for _ in range(1000):                  # 64 MB to a client that never reads (non-blocking
            server.send(b"x" * 65536)          # sends: a sendall here would hang the test)
        assert server.clients == [] and server.counters["dropped"] == 1
        stuck.close()
    finally:
        server.close()
