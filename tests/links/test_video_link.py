"""The SITL video link end to end over the real socket: emulator server -> ground-station client."""
import threading
import time

import numpy as np
import pytest

from firmware_sim.links.video import VideoServer
from flightmath.video_wire import (ACK, HEADER, pack_ack, pack_header, unpack_ack,
                                   unpack_header)
from firmware_sim.world.camera import Frame as SimFrame
from groundstation.video.sources import SitlSource, open_source

W, H = 640, 480


def frame(seq, t_s, rng):
    return SimFrame(rng.integers(0, 256, (H, W), dtype=np.uint8), t_s, seq)


def test_header_round_trip_and_bad_streams():
    raw = pack_header(7, 1_234_567, 98_765_432_100, W, H)
    assert len(raw) == HEADER.size == 56
    assert unpack_header(raw) == dict(seq=7, t_vehicle_us=1_234_567, t_host_ns=98_765_432_100,
                                      width=W, height=H, payload_len=W * H, lockstep=False,
                                      radio_bytes=0, t_sent_ns=0)
    lock = unpack_header(pack_header(8, 5, 6, W, H, flags=1, radio_bytes=2 ** 40 + 3, t_sent_ns=9))
    assert lock["lockstep"] and lock["radio_bytes"] == 2 ** 40 + 3 and lock["t_sent_ns"] == 9
    with pytest.raises(ValueError, match="magic"):
        unpack_header(b"XXXX" + raw[4:])
    with pytest.raises(ValueError, match="flags"):
        unpack_header(pack_header(8, 5, 6, W, H, flags=6))
    with pytest.raises(ValueError, match="version 1"):
        unpack_header(raw[:4] + (1).to_bytes(2, "little") + raw[6:])
    with pytest.raises(ValueError, match="header of 40 B"):
        unpack_header(raw[:40])
    assert unpack_ack(pack_ack(2 ** 32 + 5, 123_456)) == (5, 123_456) and ACK.size == 16
    with pytest.raises(ValueError, match="ack magic"):
        unpack_ack(b"NOPE" + pack_ack(1, 2)[4:])


def test_frames_arrive_intact_in_order_with_their_timestamps_after_the_latency():
    rng = np.random.default_rng(0)
    with VideoServer(latency_s=0.05) as server:
        src = open_source(f"sitl:127.0.0.1:{server.port}", type("C", (), dict(width_px=W, height_px=H))())
        assert isinstance(src, SitlSource)
        time.sleep(0.05)                              # let the server accept
        got, delays = [], []

        def reader():                                 # the ground station, reading as it arrives
            while len(got) < 10:
                g = src.read(timeout_s=1.0)
                if g is None:
                    return
                delays.append(time.monotonic() - g.t_host_s)
                got.append(g)
        thread = threading.Thread(target=reader)
        thread.start()
        sent = []
        for k in range(10):
            f = frame(k, 0.04 * k, rng)
            t_host_ns = time.monotonic_ns()
            server.send(f, t_host_ns=t_host_ns)
            sent.append((f, t_host_ns))
            time.sleep(0.01)
        thread.join(5.0)
        src.close()
    assert len(got) == 10
    for (f, t_host_ns), g in zip(sent, got):
        assert g.seq == f.seq and np.array_equal(g.image, f.image)
        assert g.t_vehicle_s == pytest.approx(f.t_capture_s, abs=1e-6)
        assert g.t_host_s == pytest.approx(t_host_ns * 1e-9, abs=1e-9)
    assert min(delays) >= 0.049 and max(delays) < 0.05 + 0.01
    assert server.counters["sent"] == 10 and server.counters["dropped_queue"] == 0


def test_a_slow_reader_causes_counted_drops_not_memory_growth():
    rng = np.random.default_rng(1)
    images = [frame(k, 0.0, rng) for k in range(4)]
    with VideoServer(max_queue=4) as server:
        src = SitlSource("127.0.0.1", server.port, W, H)
        time.sleep(0.05)
        n = 150
        start = time.perf_counter()
        peak = 0
        for k in range(n):
            server.send(SimFrame(images[k % 4].image, 0.01 * k, k))
            peak = max(peak, len(server._queue))
            time.sleep(0.002)
        assert time.perf_counter() - start < 2.0      # send() never waited for the reader
        seqs = []
        while True:
            g = src.read(timeout_s=0.3)
            if g is None:
                break
            assert np.array_equal(g.image, images[g.seq % 4].image)
            seqs.append(g.seq)
            time.sleep(0.02)                          # the slow reader
        src.close()
    c = server.counters
    assert peak <= 4
    assert c["dropped_queue"] > 0
    assert c["sent"] + c["dropped_queue"] + c["dropped_no_client"] + c["queued"] == n
    assert seqs == sorted(seqs) and len(seqs) == c["sent"] and seqs[-1] == n - 1


def test_frames_due_with_no_client_are_dropped_and_counted():
    with VideoServer() as server:
        for k in range(5):
            server.send(SimFrame(np.zeros((H, W), np.uint8), 0.04 * k, k))
        deadline = time.monotonic() + 1.0
        while server.counters["dropped_no_client"] < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert server.counters["dropped_no_client"] == 5
    with pytest.raises(RuntimeError, match="closed"):
        server.send(SimFrame(np.zeros((H, W), np.uint8), 0.0, 0))
    server.close()                                    # idempotent


def test_a_stream_of_the_wrong_size_is_an_error_naming_both_sizes():
    with VideoServer() as server:
        src = SitlSource("127.0.0.1", server.port, W, H)
        time.sleep(0.05)
        server.send(SimFrame(np.zeros((240, 320), np.uint8), 0.0, 0))
        with pytest.raises(ValueError, match="320x240.*640x480"):
            src.read(timeout_s=1.0)
        src.close()
