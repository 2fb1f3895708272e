"""Transports: connection strings, a serial port on real ptys that is unplugged and replugged,
TCP and UDP loopback."""
import os
import socket
import time
import tty

import pytest
import serial

from groundstation.link.transport import (Endpoint, SerialTransport, TcpTransport, UdpTransport,
                                          open_transport, parse_connection_string)


@pytest.mark.parametrize("text, expected", [
    ("/dev/ttyUSB0,57600", Endpoint("serial", "/dev/ttyUSB0", 57600)),
    ("/dev/ttyUSB0", Endpoint("serial", "/dev/ttyUSB0", 57600)),
    (" /dev/ttyACM1,115200 ", Endpoint("serial", "/dev/ttyACM1", 115200)),
    ("COM3,57600", Endpoint("serial", "COM3", 57600)),
    ("tcp:127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
    ("udp:0.0.0.0:14550", Endpoint("udp", "0.0.0.0", 14550)),
    ("udp::14550", Endpoint("udp", "0.0.0.0", 14550)),
    ("udpin:localhost:14550", Endpoint("udp", "localhost", 14550)),
    ("udpout:10.0.0.2:14550", Endpoint("udpout", "10.0.0.2", 14550)),
])
def test_connection_strings_as_mavproxy_writes_them(text, expected):
    assert parse_connection_string(text) == expected


@pytest.mark.parametrize("text, names", [
    ("", "empty"),
    ("/dev/ttyUSB0,fast", "baud 'fast'"),
    ("/dev/ttyUSB0,-9600", "baud must be positive"),
    (",57600", "no serial device"),
    ("tcp:localhost", "needs HOST:PORT"),
    ("tcp::5760", "needs a host"),
    ("udp:host:abc", "port 'abc'"),
    ("udpout:host:70000", "outside 1..65535"),
    ("tcpin:0.0.0.0:5760", "'tcpin' is not supported"),
    ("serail:/dev/ttyUSB0", "unknown scheme 'serail'"),
])
def test_bad_connection_strings_say_what_is_wrong(text, names):
    with pytest.raises(ValueError, match=names):
        parse_connection_string(text)


def test_a_missing_device_fails_at_open_naming_it(tmp_path):
    with pytest.raises(serial.SerialException, match="no_such_tty"):
        open_transport(str(tmp_path / "no_such_tty") + ",57600")


def new_pty():
    master, slave = os.openpty()
    tty.setraw(slave)
    return master, slave


def point(link, target):
    tmp = str(link) + ".new"
    os.symlink(target, tmp)
    os.replace(tmp, link)        # atomic, like udev re-creating /dev/serial/by-id/...


def read_until(transport, want, timeout_s=3.0, poke=None):
    got, deadline = b"", time.monotonic() + timeout_s
    while len(got) < len(want) and time.monotonic() < deadline:
        if poke is not None and transport.is_open:
            poke()
        got += transport.read(64, 0.05)
    return got


def test_serial_port_survives_unplug_and_replug(tmp_path):
    link = tmp_path / "ttyRADIO"
    master, slave = new_pty()
    point(link, os.ttyname(slave))
    tr = open_transport(f"{link},57600", reopen_interval_s=0.2)
    assert isinstance(tr, SerialTransport) and tr.baud == 57600
    os.close(slave)              # only the transport holds the device now
    try:
        os.write(master, b"before")
        assert read_until(tr, b"before") == b"before"
        tr.write(b"up")
        assert os.read(master, 16) == b"up"

        os.close(master)         # unplug: the device node goes away
        os.remove(link)
        assert tr.read(64, 0.1) == b""           # no exception
        assert not tr.is_open and tr.counters.disconnects == 1
        tr.write(b"lost")                        # dropped, counted, no exception
        time.sleep(0.45)
        assert tr.read(64, 0.05) == b""
        assert tr.counters.reopen_attempts >= 1 and tr.counters.reopen_successes == 0

        master, slave = new_pty()                # replug: a new pty, same path
        point(link, os.ttyname(slave))
        got = read_until(tr, b"x", poke=lambda: os.write(master, b"x"))
        assert got.startswith(b"x")
        assert tr.is_open and tr.counters.reopen_successes == 1
        assert tr.counters.bytes_dropped >= 4
        tr.write(b"again")
        time.sleep(0.05)
        assert os.read(master, 16) == b"again"
        os.close(slave)
    finally:
        tr.close()
        os.close(master)
    assert not tr.is_open


def test_tcp_client_round_trip_and_reconnect():
    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]
    tr = open_transport(f"tcp:127.0.0.1:{port}", reopen_interval_s=0.1)
    assert isinstance(tr, TcpTransport)
    conn, _ = server.accept()
    conn.sendall(b"hello")
    assert read_until(tr, b"hello") == b"hello"
    tr.write(b"back")
    assert conn.recv(16) == b"back"
    conn.close()                                  # the simulator restarts
    assert read_until(tr, b"z", timeout_s=0.3) == b""
    assert tr.counters.disconnects == 1
    server.settimeout(2.0)
    tr.read(1, 0.3)                               # lets the transport reconnect
    conn, _ = server.accept()
    conn.sendall(b"z")
    assert read_until(tr, b"z") == b"z" and tr.counters.reopen_successes >= 1
    conn.close()
    tr.close()
    server.close()


def test_udp_listen_answers_the_last_sender():
    listen = open_transport("udp:127.0.0.1:0")
    assert isinstance(listen, UdpTransport)
    port = listen.local_address[1]
    out = open_transport(f"udpout:127.0.0.1:{port}")
    listen.write(b"nobody yet")                   # no peer heard yet: dropped
    assert listen.counters.bytes_dropped == 10
    out.write(b"ping" * 10)
    assert listen.read(16, 1.0) == b"ping" * 4    # long datagrams come out in pieces
    assert listen.read(64, 0.0) == b"ping" * 6
    listen.write(b"pong")
    assert out.read(64, 1.0) == b"pong"
    listen.close()
    out.close()
