"""Ground-station frame sources: files, folders, USB errors, the SITL client, the checks."""
import socket
import struct
import threading
import time

import cv2
import numpy as np
import pytest

from flightmath.camera import CameraParams
from groundstation.video import (FolderSource, FrameSource, SitlSource, UsbSource, VideoFileSource,
                                 open_source)

CAM = CameraParams()
W, H = CAM.width_px, CAM.height_px


def pattern(k, w=W, h=H):
    """A frame whose content encodes its index (survives JPEG): mean grey 40 + 10 k."""
    img = np.full((h, w), 40 + 10 * k, np.uint8)
    img[100:140, 100 + 20 * k:140 + 20 * k] = 250
    return img


def write_avi(path, n, fps=25.0, size=(W, H)):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size, True)
    assert writer.isOpened()
    for k in range(n):
        writer.write(cv2.cvtColor(pattern(k, *size), cv2.COLOR_GRAY2BGR))
    writer.release()


def test_video_file_reads_back_grey_frames_with_times_from_its_frame_rate(tmp_path):
    path = tmp_path / "clip.avi"
    write_avi(path, 8, fps=20.0)
    src = open_source(str(path), CAM, start_s=100.0)
    assert isinstance(src, VideoFileSource)
    frames = []
    while (f := src.read()) is not None:
        frames.append(f)
    assert src.exhausted and len(frames) == 8
    for k, f in enumerate(frames):
        assert f.image.shape == (H, W) and f.image.dtype == np.uint8
        assert f.seq == k and f.t_host_s == pytest.approx(100.0 + k / 20.0)
        assert abs(float(f.image[300:400, 300:400].mean()) - (40 + 10 * k)) < 3
    assert src.counters["converted_colour"] == 8 and src.counters["frames"] == 8
    src.close()
    forced = VideoFileSource(path, W, H, rate_hz=50.0)
    forced.read()
    assert forced.read().t_host_s == pytest.approx(0.02)


def test_video_file_of_the_wrong_size_names_both_sizes(tmp_path):
    path = tmp_path / "small.avi"
    write_avi(path, 2, size=(320, 240))
    src = open_source(str(path), CAM)
    with pytest.raises(ValueError, match=r"320x240.*640x480"):
        src.read()


def test_missing_or_unreadable_video_file_is_an_error_naming_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothere.avi"):
        open_source(str(tmp_path / "nothere.avi"), CAM)
    junk = tmp_path / "junk.avi"
    junk.write_text("not a video")
    with pytest.raises(ValueError, match="junk.avi"):
        open_source(str(junk), CAM)


def test_image_folder_in_natural_order_with_times_from_the_rate(tmp_path):
    for k in (1, 2, 10, 3):                    # natural order 1, 2, 3, 10
        img = pattern(k)
        if k == 3:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)      # a colour file among grey ones
        cv2.imwrite(str(tmp_path / f"frame{k}.png"), img)
    (tmp_path / "notes.txt").write_text("ignored")
    src = open_source(str(tmp_path), CAM, rate_hz=10.0)
    assert isinstance(src, FolderSource)
    got = [src.read() for _ in range(4)]
    assert src.read() is None and src.exhausted
    assert [int(round((f.image[300, 300] - 40) / 10)) for f in got] == [1, 2, 3, 10]
    assert [f.t_host_s for f in got] == pytest.approx([0.0, 0.1, 0.2, 0.3])
    assert src.counters["converted_colour"] == 1


def test_image_folder_errors(tmp_path):
    with pytest.raises(ValueError, match="no image files"):
        FolderSource(tmp_path, W, H, 25.0)
    cv2.imwrite(str(tmp_path / "a.png"), pattern(0, 100, 80))
    with pytest.raises(ValueError, match=r"100x80.*640x480"):
        FolderSource(tmp_path, W, H, 25.0).read()
    with pytest.raises(FileNotFoundError, match="absent"):
        FolderSource(tmp_path / "absent", W, H, 25.0)


def test_missing_capture_device_is_a_clear_error():
    with pytest.raises(FileNotFoundError, match="/dev/video99"):
        open_source("/dev/video99", CAM)
    with pytest.raises(ValueError, match="capture device 57"):
        open_source("usb:57", CAM)
    assert issubclass(UsbSource, FrameSource)


class Scripted(FrameSource):
    """A source replaying (image, time) pairs, to test the shared checks."""

    def __init__(self, items):
        super().__init__(W, H)
        self.items = list(items)

    def _next(self, timeout_s):
        if not self.items:
            return None
        img, t = self.items.pop(0)
        return img, t, len(self.items), None


def test_frames_whose_time_goes_backwards_or_repeats_are_dropped_and_counted():
    img = np.zeros((H, W), np.uint8)
    src = Scripted([(img, t) for t in (0.0, 0.04, 0.02, 0.04, 0.08, 0.12)])
    times = []
    while (f := src.read(timeout_s=0.1)) is not None:
        times.append(f.t_host_s)
    assert times == [0.0, 0.04, 0.08, 0.12]
    assert src.counters["dropped_backwards"] == 2


def test_bgra_frames_are_converted_to_grey():
    bgra = np.zeros((H, W, 4), np.uint8)
    bgra[..., 1] = 200                                   # pure green
    f = Scripted([(bgra, 0.0)]).read()
    assert f.image.shape == (H, W) and abs(int(f.image[0, 0]) - round(0.587 * 200)) <= 1


def serve_raw(chunks, pause_s):
    """A bare TCP server (written here, not the emulator's) sending byte chunks with pauses."""
    listener = socket.create_server(("127.0.0.1", 0))

    def run():
        conn, _ = listener.accept()
        for c in chunks:
            conn.sendall(c)
            time.sleep(pause_s)
        time.sleep(0.5)
        conn.close()
        listener.close()
    threading.Thread(target=run, daemon=True).start()
    return listener.getsockname()[1]


def test_sitl_client_parses_the_documented_wire_format_across_partial_reads():
    img = pattern(3)
    header = struct.pack("<4sHHIqqHHIIQq", b"FLVF", 2, 56, 42, 1_500_000, 7_000_000_000, W, H,
                         W * H, 0, 0, 0)
    data = header + img.tobytes()
    port = serve_raw([data[:25], data[25:1000], data[1000:]], pause_s=0.15)
    src = open_source(f"sitl:127.0.0.1:{port}", CAM)
    assert src.read(timeout_s=0.05) is None              # only part of the header so far
    f = src.read(timeout_s=2.0)
    assert f is not None and f.seq == 42 and np.array_equal(f.image, img)
    assert f.t_vehicle_s == pytest.approx(1.5) and f.t_host_s == pytest.approx(7.0)
    src.close()


def test_lockstep_frames_wait_for_the_telemetry_and_are_acknowledged_with_the_byte_count():
    """The documented lockstep handshake, against a bare server written here."""
    listener = socket.create_server(("127.0.0.1", 0))
    acks = []

    def server():
        conn, _ = listener.accept()
        for seq in (5, 6):
            head = struct.pack("<4sHHIqqHHIIQq", b"FLVF", 2, 56, seq, seq * 40_000, seq * 40_000_000,
                               W, H, W * H, 1, 1000 * seq, seq * 40_000_000 + 10_000_000)
            conn.sendall(head + pattern(seq).tobytes())
            acks.append(conn.recv(16))          # the simulation waits here for the ack
        conn.close()
        listener.close()
    thread = threading.Thread(target=server, daemon=True)
    thread.start()

    class Peer:                                  # what the link does: count and wait
        def __init__(self):
            self.calls, self.written = [], 0

        def before_frame(self, radio_bytes, t_sent_s):
            self.calls.append((radio_bytes, round(t_sent_s, 6)))

        def tx_bytes(self):
            return self.written

    src = open_source(f"sitl:127.0.0.1:{listener.getsockname()[1]}", CAM)
    with pytest.raises(ValueError, match="attach_lockstep"):
        src.read(timeout_s=2.0)                  # a lockstep stream without a peer
    src.close()
    thread.join(3.0)
    acks.clear()
    listener = socket.create_server(("127.0.0.1", 0))
    thread = threading.Thread(target=server, daemon=True)
    thread.start()
    src = open_source(f"sitl:127.0.0.1:{listener.getsockname()[1]}", CAM)
    peer = Peer()
    src.attach_lockstep(peer)
    f = src.read(timeout_s=2.0)
    assert f.seq == 5 and peer.calls == [(5000, 0.21)] and acks == []   # not acked yet
    peer.written = 123
    f = src.read(timeout_s=2.0)                  # reading on acknowledges frame 5 first
    assert f.seq == 6 and peer.calls[-1] == (6000, 0.25)
    peer.written = 456
    src.close()                                  # and closing acknowledges the last one
    thread.join(3.0)
    assert [struct.unpack("<4sIQ", a) for a in acks] == [(b"FLVA", 5, 123), (b"FLVA", 6, 456)]


def test_sitl_client_rejects_a_foreign_stream_and_bad_specs():
    port = serve_raw([b"HTTP/1.1 200 OK\r\n" + b"x" * 60], pause_s=0.0)
    src = SitlSource("127.0.0.1", port, W, H)
    with pytest.raises(ValueError, match="magic"):
        src.read(timeout_s=1.0)
    src.close()
    with pytest.raises(ValueError, match="sitl:HOST:PORT"):
        open_source("sitl:localhost", CAM)
    free = socket.create_server(("127.0.0.1", 0))
    port = free.getsockname()[1]
    free.close()
    with pytest.raises(ConnectionError, match=f"127.0.0.1:{port}"):
        open_source(f"sitl:127.0.0.1:{port}", CAM)


def test_the_ground_station_video_package_does_not_import_the_emulator():
    import subprocess
    import sys
    code = ("import sys, groundstation.video.sources; "
            "sys.exit(any(m.startswith('firmware_sim') for m in sys.modules))")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
