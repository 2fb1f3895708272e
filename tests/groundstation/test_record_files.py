"""The recording's files (groundstation/record.py) without a flight: a recorder fed by a
stand-in flight loop, read back, then damaged the ways a killed process or a bad disk
damages it.  The oracle is what was fed in: the pixels of each frame (lossless), its
times, the values of each row; and for damage, the error must name the file."""
from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from flightmath.camera import CameraParams
import flowland_configs
from flightmath.params import load
from flightmath.vehicle import Vehicle
from groundstation.control.flow_control import FlowControlState, FlowGains
from groundstation.control.thrust_vector import attitude_from_thrust_vector
from groundstation.flight import FlightLoop
from groundstation.flight.control import ControlState
from groundstation.flight.perceive import FlowAttitude
from groundstation.flow.pipeline import FlowParams
from groundstation.mission import Law, MissionParams, MissionState, Phase
from groundstation.record import (COLUMNS, FRAMES, META, TABLE, FlightRecorder, RecordingError,
                                  check_folder, open_recording, read_table)
from groundstation.video.sources import Frame


class _Client:
    system_id, component_id, target_system, target_component = 255, 190, 1, 1

    def __init__(self):
        self.listeners = []
        self.vehicle_state = SimpleNamespace(mode_name="GUIDED_NOGPS", armed=True)

    def add_listener(self, cb):
        self.listeners.append(cb)

    def remove_listener(self, cb):
        self.listeners.remove(cb)

    def latest(self, kind):
        if kind == "DISTANCE_SENSOR":
            return SimpleNamespace(current_distance=123, min_distance=20, max_distance=700)
        if kind == "ATTITUDE_QUATERNION":
            return SimpleNamespace(q1=1.0, q2=0.0, q3=0.0, q4=0.0)
        return None

    def statustexts(self):
        return [(0.0, 6, "hello")]

    def link_report(self):
        return SimpleNamespace(rx_bytes_per_s=3000.0, tx_bytes_per_s=400.0, loss_fraction=0.0,
                               rtt_last_s=None)


def _loop():
    """A real FlightLoop (no source, no pipeline run) over the fake client, hovering on flow:
    the recorder reads it as it reads a flying one."""
    loop = FlightLoop(_Client(), None, SimpleNamespace(camera=CameraParams(), params=FlowParams()),
                      load(flowland_configs.DIR / "vehicle.toml", Vehicle), FlowGains(),
                      MissionParams(), lockstep=True)
    loop.state = MissionState(phase=Phase.HOVER)
    loop.control = ControlState(law=Law.HOVER, yaw_hold_rad=0.25,
                                ctrl=FlowControlState(np.array([0.1, -0.2, 0.0])))
    return loop


def _record(folder, n=6, encoding="png", seed=3):
    """``n`` steps, the third without a frame; returns what was fed."""
    rng = np.random.default_rng(seed)
    loop = _loop()
    rec = FlightRecorder(folder, image_encoding=encoding)
    rec.attach(loop, scenario="test")
    msg = SimpleNamespace(get_msgbuf=lambda: b"\xfd\x01\x02")
    fed = []
    for k in range(n):
        for cb in loop.client.listeners:
            cb(msg, k * 0.04)
        img = rng.integers(0, 256, (48, 64), dtype=np.uint8)     # noise: no lossy codec keeps it
        frame = None if k == 2 else Frame(img, 10.0 + 0.04 * k, 100 + k, 5.0 + 0.04 * k)
        loop.perceiver.flow_att = FlowAttitude(np.array([1.0, 0.0, 0.0, 0.0]), 5.0 + 0.04 * k)
        u = np.array([0.1 * k, -0.2, 12.0 + k / 7])
        sp = attitude_from_thrust_vector(u, 0.25, math.radians(20), 1.0, 30.0)
        row = {"t": 0.04 * k, "phase": "HOVER", "flow_valid": True, "latency_s": 0.06,
               "sonar_m": 1.23, "h_ratio": 1.0}
        loop.recorder.step(loop, frame, None, u, sp, row)
        fed.append((frame, u, sp))
    counts = rec.close()
    return fed, counts


def test_frames_and_rows_read_back_exactly(tmp_path):
    for encoding in ("png", "raw"):
        folder = tmp_path / encoding
        fed, counts = _record(folder, encoding=encoding)
        assert counts["rows"] == 6 and counts["frames"] == 5 and counts["dropped"] == 0
        r = open_recording(folder)
        assert r.complete and r.problems == []
        assert r.meta["scenario"] == "test" and r.meta["gains"]["kp_n_s"] == [1.5, 1.5, 4.0]
        assert len(r.rows) == 6
        for row, (frame, u, sp) in zip(r.rows, fed):
            if frame is None:
                assert row["frame_seq"] is None
                continue
            assert np.array_equal(r.image(row["frame_seq"]), frame.image)   # lossless
            assert row["frame_t_host_s"] == frame.t_host_s                     # exact floats
            assert row["frame_t_vehicle_s"] == frame.t_vehicle_s
            header = r.frame_index[frame.seq][1]
            assert header[2] == round(frame.t_host_s * 1e9)
            assert [row["u_x"], row["u_y"], row["u_z"]] == list(u)           # bit for bit
            assert [row[f"sp_q{a}"] for a in "wxyz"] == list(sp.q)
            assert row["thrust_n"] == sp.thrust_n
        assert [row["n_rx"] for row in r.rows] == [1, 2, 3, 4, 5, 6]
        assert r.rows[0]["mode"] == "GUIDED_NOGPS" and r.rows[0]["armed"] is True
        assert r.rows[0]["link_rx_Bps"] == 3000.0 and r.rows[1]["link_rx_Bps"] is None
        assert r.rows[0]["int_y"] == -0.2 and r.rows[0]["sonar_h_m"] == 1.23
        assert (folder / "rx_anchor.hex").read_text().strip() == "fd0102"


def test_a_recording_cut_short_opens_up_to_the_cut(tmp_path):
    _record(tmp_path / "r")
    folder = tmp_path / "r"
    (folder / "end.json").unlink()
    table = (folder / TABLE).read_bytes()
    (folder / TABLE).write_bytes(table[:-25])             # the last row half written
    frames = (folder / FRAMES).read_bytes()
    (folder / FRAMES).write_bytes(frames[:-10])           # the last frame half written
    r = open_recording(folder)
    assert not r.complete
    text = "\n".join(r.problems)
    assert "flight.csv: the last line" in text and "cut short" in text
    assert "frames.bin: the last frame record" in text
    assert "no end.json" in text
    # row 5's frame (seq 105) is the damaged one: the table is read up to row 4
    assert [row["step"] for row in r.rows] == [0, 1, 2, 3, 4]
    assert 105 not in r.frame_index


@pytest.mark.parametrize("damage, expect", [
    (lambda f: (f / META).unlink(), "meta.json: missing"),
    (lambda f: (f / META).write_text("{not json"), "meta.json: not valid JSON"),
    (lambda f: (f / META).write_text(json.dumps({"format": "other/9"})), "format 'other/9'"),
    (lambda f: (f / TABLE).unlink(), "flight.csv: missing"),
    (lambda f: (f / TABLE).write_text("a,b\n1,2\n"), "flight.csv: line 1 is not this version"),
    (lambda f: (f / FRAMES).write_bytes(b"JUNK" + (f / FRAMES).read_bytes()[4:]),
     "frames.bin: byte 0 does not start a frame record"),
])
def test_a_damaged_recording_is_refused_naming_the_file(tmp_path, damage, expect):
    _record(tmp_path / "r")
    damage(tmp_path / "r")
    with pytest.raises(RecordingError, match=expect.replace("(", r"\(").replace(")", r"\)")):
        open_recording(tmp_path / "r")


def test_a_bad_cell_names_the_line_and_column(tmp_path):
    _record(tmp_path / "r")
    path = tmp_path / "r" / TABLE
    lines = path.read_text().splitlines()
    cells = lines[3].split(",")
    cells[COLUMNS.index("u_x")] = "twelve"
    lines[3] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingError, match=r"flight.csv: line 4, column u_x"):
        read_table(path)
    with pytest.raises(RecordingError, match=r"no such recording folder"):
        open_recording(tmp_path / "nothing")


def test_the_folder_must_be_new_or_empty(tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    with pytest.raises(ValueError, match="not empty"):
        check_folder(tmp_path / "full")
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="not a folder"):
        check_folder(tmp_path / "file")
    assert check_folder(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"


def test_a_camera_frame_without_vehicle_time_and_jpeg_bytes_as_they_came(tmp_path):
    """A USB camera's frame: no vehicle time; a source that keeps the camera's JPEG bytes
    (``frame.encoded``) has them stored untouched, not re-encoded."""
    import cv2
    from groundstation.record import ENC_JPEG, NO_VEHICLE_TIME
    rng = np.random.default_rng(8)
    loop = _loop()
    rec = FlightRecorder(tmp_path / "usb")
    rec.attach(loop)
    img = cv2.GaussianBlur(rng.integers(0, 256, (48, 64), dtype=np.uint8), (5, 5), 2)
    ok, jpeg = cv2.imencode(".jpg", img)
    frame = SimpleNamespace(image=cv2.imdecode(jpeg, cv2.IMREAD_GRAYSCALE), t_host_s=3.5, seq=7,
                            t_vehicle_s=None, encoded=jpeg.tobytes())
    loop.recorder.step(loop, frame, None, None, None, {"t": 3.5, "phase": "CONNECT"})
    loop.recorder.step(loop, Frame(img, 3.54, 8, None), None, None, None,
                       {"t": 3.54, "phase": "CONNECT"})
    rec.close()
    r = open_recording(tmp_path / "usb")
    assert r.rows[0]["frame_t_vehicle_s"] is None and r.rows[0]["frame_t_host_s"] == 3.5
    assert r.frame_index[7][1][3] == NO_VEHICLE_TIME
    assert r.payload(7) == (ENC_JPEG, jpeg.tobytes())                     # byte for byte
    assert np.array_equal(r.image(7), frame.image)
    assert np.array_equal(r.image(8), img)


def test_mission_events_are_found_in_a_bounded_log(tmp_path):
    """The mission keeps only its newest log lines: new events are told by content."""
    from groundstation.record import StepRows
    loop = _loop()
    loop.state = MissionState(phase=Phase.HOVER,
                              log=tuple(f"{k:7.2f} HOVER: line {k}" for k in range(256)))
    rows = StepRows(loop)
    assert rows._new_events(loop.state.log) == ()
    grown = loop.state.log[2:] + ("  99.00 LAND: a", "  99.10 LAND: b")      # still 256 long
    assert len(grown) == 256
    assert rows._new_events(grown) == ("  99.00 LAND: a", "  99.10 LAND: b")
    assert rows._new_events(grown) == ()
    assert rows._new_events(grown[1:] + ("  99.20 TOUCHDOWN: c",)) == ("  99.20 TOUCHDOWN: c",)
