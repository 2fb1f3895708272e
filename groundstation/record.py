"""``--record DIR``: every flight kept whole, written as it happens (issue 14).

A recording is a folder::

    meta.json      what the flight was flown with: camera, vehicle, gains, mission, flow
                   pipeline options, tilt limit, attitude lag, ids; written before the first
                   frame (atomically: a temporary file renamed)
    frames.bin     every frame exactly as the pipeline received it, lossless, in order:
                   a 48-byte header per record (:data:`FRAME_HEADER`: magic ``FLFR``, seq,
                   capture time on the host clock (ns), capture time on the vehicle clock
                   (us, or INT64_MIN when the source has none), wall clock (ns), encoding
                   (1 PNG, 0 raw grey, 2 JPEG bytes as the camera sent them), width, height,
                   payload length) and the payload
    flight.csv     one row a loop step (a video frame, or a step without one), columns
                   :data:`COLUMNS`: the frame's times, what the flow pipeline got (attitude,
                   vehicle time) and gave (w, quality, reason), the mission phase and law,
                   the sonar height used, the thrust vector, the attitude/thrust setpoint
                   sent, integral terms and saturation, the scheduled gains, latency, the
                   vehicle's mode, armed state, attitude estimate, motors and link
    flight.tlog    every MAVLink packet both ways (the client's own tlog, MAVProxy format)
    rx_anchor.hex  the first packet the recorder heard, which pins its message count
                   (column ``n_rx``) to a place in the tlog
    truth.csv      SITL only, written at the end: the emulator's ground truth (the report's
                   true height and position; no controller ever sees it)
    end.json       written on a clean close only: the counts; a folder without it was cut
                   short (it still opens: :func:`open_recording`)

Nothing waits for the end: a writer thread takes each step's frame and row in order,
encodes the frame, appends it to ``frames.bin``, appends the row to ``flight.csv`` and
flushes both to the kernel, so a process killed with SIGKILL loses at most the steps in
the writer's queue (``queue_frames``, default 32, a second and a quarter; in practice the
queue holds 0-2) and the tlog's last second (the client flushes it once a second).  A
frame that finds two more queued behind it is stored raw instead of PNG (lossless either
way), so the writer catches up without CPU and the flight loop never waits for it.  A half-written record at the end of
a file is dropped by the reader and said so in :attr:`Recording.problems`.

The recorder never stops a flight: if the disk fails it says so once on stderr, counts
what it could not write (``dropped``) and goes on.

Cost: PNG (zlib level 1, RLE) of a 640x480 grey frame is ~13 ms of the writer thread on
a loaded core (cv2 releases the GIL).  Measured on SITL's textured frames: 106 kB a frame, 2.6 MB a second
of flight, ~160 MB a minute (the table 1.1 MB and the tlog 0.33 MB of it); a real camera's
sensor noise compresses worse.  ``image_encoding="raw"`` stores the pixels as they are
(307 kB a frame, 460 MB a minute) for no encoding cost.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import queue
import struct
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flightmath import atomic_file

FORMAT = "flowland-recording/1"
META, FRAMES, TABLE, TLOG, ANCHOR, END, TRUTH = (
    "meta.json", "frames.bin", "flight.csv", "flight.tlog", "rx_anchor.hex", "end.json",
    "truth.csv")

FRAME_MAGIC = b"FLFR"
#: magic, seq, t_host_ns, t_vehicle_us, t_wall_ns, encoding, (pad), width, height, length
FRAME_HEADER = struct.Struct("<4sIqqqBxHHI")
NO_VEHICLE_TIME = -(1 << 63)
ENC_RAW, ENC_PNG, ENC_JPEG = 0, 1, 2
ENCODINGS = {"raw": ENC_RAW, "png": ENC_PNG}

#: flight.csv's columns, in order.  Units: s, 1/s, N, m, px, deg for angles only in names
#: ending ``_deg``; quaternions scalar first, body FRD -> NED.
COLUMNS = (
    # the step and its frame
    "step", "t_host_s", "t_wall_s", "frame_seq", "frame_t_host_s", "frame_t_vehicle_s",
    "latency_s", "n_rx",
    # what the flow pipeline was given (only on a step that called it)
    "pipeline", "t_frame_s", "qf_w", "qf_x", "qf_y", "qf_z",
    # what it gave
    "est_t_s", "flow_valid", "reason", "n_tracked", "n_inliers", "residual_px", "texture",
    "condition", "est_dt_s", "w_x", "w_y", "w_z",
    # the mission and the law
    "phase", "law", "on_flow", "yaw_hold_rad", "event",
    "sonar_h_m", "sonar_rate_m_s", "u_x", "u_y", "u_z", "sp_qw", "sp_qx", "sp_qy", "sp_qz",
    "thrust_n", "thrust_frac", "tilt_clamped", "thrust_clamped", "int_x", "int_y", "int_z",
    "height_scale", "k_h_1_s", "w_star_1_s", "h_ratio", "flow_h_m", "resent",
    # the vehicle as last heard
    "mode", "armed", "att_qw", "att_qx", "att_qy", "att_qz", "sonar_m",
    "pwm1", "pwm2", "pwm3", "pwm4", "statustexts",
    # the link (every 25th step)
    "link_rx_Bps", "link_tx_Bps", "link_loss", "link_rtt_ms",
)
_TEXT = {"reason", "phase", "law", "event", "mode"}
_INT = {"step", "frame_seq", "n_rx", "n_tracked", "n_inliers", "pwm1", "pwm2", "pwm3", "pwm4",
        "statustexts"}
_BOOL = {"pipeline", "flow_valid", "on_flow", "tilt_clamped", "thrust_clamped", "resent",
         "armed"}


class RecordingError(ValueError):
    """A recording that cannot be read: names the file and what is wrong with it."""


def check_folder(folder) -> Path:
    """``--record DIR`` checked before anything starts: new or empty, parent creatable."""
    path = Path(folder)
    if path.exists() and not path.is_dir():
        raise ValueError(f"--record {folder}: exists and is not a folder")
    if path.is_dir() and any(path.iterdir()):
        raise ValueError(f"--record {folder}: the folder is not empty (a recording goes in a "
                         f"new or empty folder)")
    parent = path.parent if not path.exists() else path
    while not parent.exists():
        parent = parent.parent
    if not os.access(parent, os.W_OK):
        raise ValueError(f"--record {folder}: {parent} is not writable")
    return path


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (float, np.floating)):
        return "" if not math.isfinite(float(v)) else repr(float(v))
    return str(v)


class StepRows:
    """``loop.recorder``: builds each step's row (:data:`COLUMNS`) once from the loop and
    its client, and hands it with the step's frame to every sink (``sink(row, frame)``):
    the :class:`FlightRecorder`, the Rerun view's tuning panels.  Get the one a loop has
    with :func:`step_rows`."""

    def __init__(self, loop):
        self.loop = loop
        self.sinks: list = []
        self.n_rx = 0
        self.anchor: bytes | None = None
        self._step = 0
        self._t_flow_seen = None
        log = loop.state.log
        self._last_event = log[-1] if log else None    # the mission log keeps its newest lines
        loop.client.add_listener(self._on_message)
        loop.recorder = self

    def _on_message(self, msg, _t_host_s) -> None:
        """Reader thread: count what the client heard; the first one anchors the count."""
        if self.anchor is None:
            self.anchor = bytes(msg.get_msgbuf())
        self.n_rx += 1

    def close(self) -> None:
        try:
            self.loop.client.remove_listener(self._on_message)
        except Exception:  # noqa: BLE001 - the client may be gone already
            pass

    def step(self, loop, frame, est, u, sp, row: dict) -> None:
        r = self.build(loop, frame, est, u, sp, row)
        for sink in self.sinks:
            sink(r, frame)

    def _new_events(self, log) -> tuple:
        """The mission log's lines since the last step (it is bounded, so by content: the
        lines after the last one seen; every line carries its time)."""
        if not log or log[-1] == self._last_event:
            return ()
        k = 0
        if self._last_event is not None:
            for j in range(len(log) - 1, -1, -1):
                if log[j] == self._last_event:
                    k = j + 1
                    break
        self._last_event = log[-1]
        return tuple(log[k:])

    def build(self, loop, frame, est, u, sp, row: dict) -> dict:
        from .control.flow_control import height_scale, scheduled_landing_gain
        from .flight import FLOW_PHASES
        c = loop.client
        r = dict.fromkeys(COLUMNS)
        r.update(step=self._step, t_host_s=row.get("t"), t_wall_s=time.time(),
                 latency_s=row.get("latency_s"), n_rx=self.n_rx,
                 phase=row.get("phase"), law=loop.law, yaw_hold_rad=loop.yaw_hold,
                 flow_valid=bool(row.get("flow_valid")))
        self._step += 1
        if frame is not None:
            r.update(frame_seq=frame.seq, frame_t_host_s=frame.t_host_s,
                     frame_t_vehicle_s=frame.t_vehicle_s)
        fa = loop.perceiver.flow_att     # the attitude the pipeline was last given
        if fa is not None and fa.t_vehicle_s != self._t_flow_seen:     # the pipeline ran
            self._t_flow_seen = fa.t_vehicle_s
            q = fa.q
            r.update(pipeline=True, t_frame_s=fa.t_vehicle_s, qf_w=q[0], qf_x=q[1], qf_y=q[2],
                     qf_z=q[3])
        else:
            r["pipeline"] = False
        if est is not None:
            r.update(est_t_s=est.t_s, reason=est.reason, n_tracked=est.n_tracked,
                     n_inliers=est.n_inliers, residual_px=est.residual_rms_px,
                     texture=est.texture, condition=est.condition, est_dt_s=est.dt_s)
            if est.w_ned is not None:
                r.update(w_x=est.w_ned[0], w_y=est.w_ned[1], w_z=est.w_ned[2])
        if row.get("bridged") and row.get("w") is not None:   # the law ran on a bridged flow
            w = row["w"]
            r.update(w_x=w[0], w_y=w[1], w_z=w[2])
        on_flow = loop.state.phase in FLOW_PHASES and loop.law is not None
        r["on_flow"] = on_flow
        r["resent"] = bool(on_flow and not r["flow_valid"] and sp is None
                           and loop.control.last_setpoint is not None)
        new = self._new_events(loop.state.log)
        if new:
            r["event"] = " | ".join(new)
        if u is not None and sp is not None:
            h = row.get("sonar_m")
            g = loop.gains
            r.update(sonar_h_m=h, sonar_rate_m_s=row.get("sonar_rate_m_s"), u_x=u[0], u_y=u[1],
                     u_z=u[2], sp_qw=sp.q[0], sp_qx=sp.q[1], sp_qy=sp.q[2], sp_qz=sp.q[3],
                     thrust_n=sp.thrust_n,
                     thrust_frac=sp.thrust_n / loop.vehicle.max_collective_thrust_n,
                     tilt_clamped=sp.tilt_clamped, thrust_clamped=sp.thrust_clamped,
                     height_scale=height_scale(g, h), h_ratio=row.get("h_ratio"))
            integral = loop.ctrl.integral
            r.update(int_x=integral[0], int_y=integral[1], int_z=integral[2])
            if loop.law == "land":
                r.update(k_h_1_s=scheduled_landing_gain(g, h), w_star_1_s=g.landing_w_star_1_s)
            if loop.odo is not None and loop.odo_h0 == loop.odo_h0:
                r["flow_h_m"] = loop.odo_h0 * loop.odo.h_ratio
        st = c.vehicle_state
        if st is not None:
            r.update(mode=st.mode_name, armed=st.armed)
        att = c.latest("ATTITUDE_QUATERNION")
        if att is not None:
            r.update(att_qw=att.q1, att_qx=att.q2, att_qy=att.q3, att_qz=att.q4)
        sonar = c.latest("DISTANCE_SENSOR")
        if sonar is not None:
            r["sonar_m"] = sonar.current_distance / 100.0
        servo = c.latest("SERVO_OUTPUT_RAW")
        if servo is not None:
            r.update(pwm1=servo.servo1_raw, pwm2=servo.servo2_raw, pwm3=servo.servo3_raw,
                     pwm4=servo.servo4_raw)
        r["statustexts"] = len(c.statustexts())
        if r["step"] % 25 == 0:
            rep = c.link_report()
            r.update(link_rx_Bps=rep.rx_bytes_per_s, link_tx_Bps=rep.tx_bytes_per_s,
                     link_loss=rep.loss_fraction,
                     link_rtt_ms=None if rep.rtt_last_s is None else 1e3 * rep.rtt_last_s)
        return r


def step_rows(loop) -> StepRows:
    """The loop's :class:`StepRows`, made (and hooked as ``loop.recorder``) on first use."""
    if not isinstance(loop.recorder, StepRows):
        StepRows(loop)
    return loop.recorder


class FlightRecorder:
    """Records one flight into ``folder`` (see the module docstring).

    Use: ``rec = FlightRecorder(DIR)``; give the client ``tlog_path=rec.tlog_path``;
    ``rec.attach(loop)`` once the :class:`~groundstation.flight.FlightLoop` exists (it
    hooks the loop through :func:`step_rows`); ``rec.close()`` at the end."""

    def __init__(self, folder, *, image_encoding: str = "png", png_compression: int = 1,
                 queue_frames: int = 32):
        self.folder = check_folder(folder)
        if image_encoding not in ENCODINGS:
            raise ValueError(f"image_encoding must be one of {sorted(ENCODINGS)}")
        self.folder.mkdir(parents=True, exist_ok=True)
        self.encoding = ENCODINGS[image_encoding]
        self.png_compression = int(png_compression)
        self.tlog_path = self.folder / TLOG
        self._frames = open(self.folder / FRAMES, "ab")
        self._table = open(self.folder / TABLE, "a", newline="", encoding="utf-8")
        self._csv = csv.writer(self._table, lineterminator="\n")
        self._csv.writerow(COLUMNS)
        self._table.flush()
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, int(queue_frames)))
        self._thread = threading.Thread(target=self._write_loop, name="flight-recorder",
                                        daemon=True)
        self._thread.start()
        self.rows = self.frames = self.dropped = self.raw_frames = 0
        self.bytes_frames = 0
        self._closed = False
        self._failed: str | None = None
        self._steps: StepRows | None = None
        self._anchor_written = False

    # -- wiring ------------------------------------------------------------------------------
    def attach(self, loop, **extra) -> None:
        """Write ``meta.json`` from the loop's configuration (plus ``extra``, e.g. the
        scenario and seed) and take every step's row from now on."""
        from flightmath.params import to_dict
        c = loop.client
        meta = {
            "format": FORMAT, "created_unix_s": time.time(), "argv": list(sys.argv),
            "lockstep": bool(loop.lockstep),
            "camera": to_dict(loop.pipeline.camera), "flow": to_dict(loop.pipeline.params),
            "vehicle": to_dict(loop.vehicle), "gains": to_dict(loop.gains),
            "mission": to_dict(loop.params), "max_tilt_deg": math.degrees(loop.max_tilt),
            "attitude_lag_s": loop.attitude_lag_s,
            "system_id": c.system_id, "component_id": c.component_id,
            "target_system": c.target_system, "target_component": c.target_component,
            "telemetry_capacity": 256, "image_encoding": self.encoding,
            **extra,
        }
        atomic_file.write_text(self.folder / META,
                               json.dumps(meta, indent=1, default=_json_default))
        self._steps = step_rows(loop)
        self._steps.sinks.append(self.take)

    def take(self, r: dict, frame) -> None:
        """A step's row and frame (the loop's thread): queued for the writer thread."""
        if self._closed:
            return
        if not self._anchor_written and self._steps is not None and self._steps.anchor:
            self._anchor_written = True
            try:
                (self.folder / ANCHOR).write_text(self._steps.anchor.hex() + "\n")
            except OSError as exc:
                self._fail(exc)
        self._queue.put((frame, [_fmt(r[k]) for k in COLUMNS]))

    # -- the writer thread ---------------------------------------------------------------------
    def _encode(self, image: np.ndarray) -> tuple[int, bytes]:
        """PNG while the writer keeps up; raw pixels (no CPU) for a frame that finds two
        more waiting behind it, so a loaded machine never makes the flight loop wait on
        the recording (the loop blocks only when the queue is full: the disk too slow)."""
        if self.encoding == ENC_PNG and self._queue.qsize() < 2:
            import cv2
            # zlib level 1 with the RLE strategy: measured on SITL frames 13 ms and 110 kB a
            # frame against 21 ms and 120 kB with the default strategy
            ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION,
                                                   self.png_compression, cv2.IMWRITE_PNG_STRATEGY,
                                                   cv2.IMWRITE_PNG_STRATEGY_RLE])
            if ok:
                return ENC_PNG, buf.tobytes()
        return ENC_RAW, np.ascontiguousarray(image, dtype=np.uint8).tobytes()

    def _write_loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            frame, cells = item
            if self._failed is not None:
                self.dropped += 1
                continue
            try:
                if frame is not None:
                    img = frame.image
                    raw = getattr(frame, "encoded", None)    # bytes as the camera sent them
                    enc, payload = (ENC_JPEG, bytes(raw)) if raw is not None else self._encode(img)
                    self.raw_frames += enc == ENC_RAW and self.encoding != ENC_RAW
                    tv = (NO_VEHICLE_TIME if frame.t_vehicle_s is None
                          else int(round(frame.t_vehicle_s * 1e6)))
                    head = FRAME_HEADER.pack(FRAME_MAGIC, frame.seq & 0xFFFFFFFF,
                                             int(round(frame.t_host_s * 1e9)), tv,
                                             time.time_ns(), enc, img.shape[1], img.shape[0],
                                             len(payload))
                    self._frames.write(head + payload)
                    self._frames.flush()
                    self.frames += 1
                    self.bytes_frames += len(head) + len(payload)
                self._csv.writerow(cells)
                self._table.flush()
                self.rows += 1
            except (OSError, ValueError) as exc:
                self._fail(exc)
                self.dropped += 1

    def _fail(self, exc) -> None:
        if self._failed is None:
            self._failed = str(exc)
            print(f"groundstation: recording to {self.folder} failed, the flight goes on: {exc}",
                  file=sys.stderr, flush=True)

    def close(self) -> dict:
        """Write what is queued, close the files, write ``end.json``; returns the counts."""
        if self._closed:
            return self.counts()
        self._closed = True
        self._queue.put(None)
        self._thread.join()
        for f in (self._frames, self._table):
            try:
                f.close()
            except OSError as exc:
                self._fail(exc)
        if self._steps is not None:
            if self.take in self._steps.sinks:
                self._steps.sinks.remove(self.take)
            if not self._steps.sinks:
                self._steps.close()
        counts = self.counts()
        try:
            (self.folder / END).write_text(json.dumps(counts) + "\n")
        except OSError as exc:
            self._fail(exc)
        return counts

    def write_truth(self, table: dict) -> None:
        """SITL only, at the end: the emulator's ground truth as ``truth.csv`` (t, position,
        velocity, deck, deck centre, attitude), for the report; never seen by a controller."""
        cols = [("t", None), ("pos", "xyz"), ("vel", "xyz"), ("deck", ("h", "vz", "gear")),
                ("centre", "xyz"), ("att", ("roll", "pitch", "yaw"))]
        head = [n if sub is None else f"{n}_{s}" for n, sub in cols for s in (sub or [None])]
        try:
            n = len(table["t"])
            with open(self.folder / TRUTH, "w", newline="") as f:
                w = csv.writer(f, lineterminator="\n")
                w.writerow(head)
                for i in range(n):
                    w.writerow([_fmt(float(table["t"][i]))] + [
                        _fmt(float(v)) for name, sub in cols[1:] for v in table[name][i]])
        except (OSError, KeyError, IndexError) as exc:
            self._fail(exc)

    def counts(self) -> dict:
        return {"rows": self.rows, "frames": self.frames, "frame_bytes": self.bytes_frames,
                "frames_raw_to_keep_up": self.raw_frames,
                "rx_messages": self._steps.n_rx if self._steps else 0, "dropped": self.dropped, "error": self._failed}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _json_default(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, Path):
        return str(v)
    raise TypeError(f"not JSON: {type(v).__name__}")


# -- reading ------------------------------------------------------------------------------------
@dataclass
class Recording:
    """An opened recording.  ``rows``: flight.csv as dicts of typed values (None for empty
    cells); ``frame_index``: frame seq -> (offset, header) in frames.bin; ``complete``: it
    was closed cleanly (end.json); ``problems``: what the reader had to drop or could not
    find, each naming the file."""
    folder: Path
    meta: dict
    rows: list
    frame_index: dict
    complete: bool
    problems: list = field(default_factory=list)
    end: dict | None = None

    def image(self, seq: int) -> np.ndarray:
        """The frame ``seq``, decoded: exactly the pixels the pipeline was given."""
        import cv2
        if seq not in self.frame_index:
            raise RecordingError(f"{self.folder / FRAMES}: no frame with seq {seq}")
        offset, (_, _, _, _, _, enc, w, h, n) = self.frame_index[seq]
        with open(self.folder / FRAMES, "rb") as f:
            f.seek(offset + FRAME_HEADER.size)
            payload = f.read(n)
        if enc == ENC_RAW:
            return np.frombuffer(payload, np.uint8).reshape(h, w)
        img = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise RecordingError(f"{self.folder / FRAMES}: frame {seq} at byte {offset} "
                                 f"does not decode")
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        return img

    def payload(self, seq: int) -> tuple[int, bytes]:
        """``(encoding, bytes)`` of frame ``seq`` as stored (a camera's JPEG as it came)."""
        if seq not in self.frame_index:
            raise RecordingError(f"{self.folder / FRAMES}: no frame with seq {seq}")
        offset, fields = self.frame_index[seq]
        with open(self.folder / FRAMES, "rb") as f:
            f.seek(offset + FRAME_HEADER.size)
            return fields[5], f.read(fields[-1])

    def column(self, name: str, rows=None) -> np.ndarray:
        """One numeric column as floats (NaN where empty)."""
        rows = self.rows if rows is None else rows
        return np.array([np.nan if r[name] is None else float(r[name]) for r in rows])

    @property
    def tlog_path(self) -> Path:
        return self.folder / TLOG


def _parse_cell(name: str, text: str):
    if text == "":
        return None
    if name in _TEXT:
        return text
    if name in _BOOL:
        if text not in ("0", "1"):
            raise ValueError(f"expected 0 or 1, got {text!r}")
        return text == "1"
    if name in _INT:
        return int(text)
    return float(text)


def read_table(path) -> tuple[list[dict], list[str]]:
    """``flight.csv`` -> (rows, problems).  A last line cut short (no newline: the process
    died while writing it) is dropped and said so; any other bad line is an error naming
    the file, the line and the column."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise RecordingError(f"{path}: missing (not a recording folder?)") from None
    problems = []
    text = data.decode("utf-8", errors="strict") if data else ""
    if text and not text.endswith("\n"):
        cut = text.rfind("\n") + 1
        problems.append(f"{path}: the last line (byte {cut}) was cut short and is ignored")
        text = text[:cut]
    lines = list(csv.reader(io.StringIO(text)))
    if not lines:
        raise RecordingError(f"{path}: empty (no header line)")
    if tuple(lines[0]) != COLUMNS:
        missing = [c for c in COLUMNS if c not in lines[0]]
        raise RecordingError(f"{path}: line 1 is not this version's header "
                             f"(missing columns: {', '.join(missing[:8]) or 'none'}; "
                             f"{len(lines[0])} columns, expected {len(COLUMNS)})")
    rows = []
    for i, cells in enumerate(lines[1:], start=2):
        if len(cells) != len(COLUMNS):
            raise RecordingError(f"{path}: line {i} has {len(cells)} fields, expected "
                                 f"{len(COLUMNS)}")
        row = {}
        for name, cell in zip(COLUMNS, cells):
            try:
                row[name] = _parse_cell(name, cell)
            except ValueError as exc:
                raise RecordingError(f"{path}: line {i}, column {name}: {exc}") from None
        rows.append(row)
    return rows, problems


def index_frames(path) -> tuple[dict, list[str]]:
    """``frames.bin`` -> ({seq: (offset, header)}, problems); a record cut short at the end
    is dropped and said so; a bad magic elsewhere is an error naming the byte."""
    path = Path(path)
    out, problems = {}, []
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise RecordingError(f"{path}: missing (not a recording folder?)") from None
    with open(path, "rb") as f:
        offset = 0
        while offset < size:
            head = f.read(FRAME_HEADER.size)
            if len(head) < FRAME_HEADER.size:
                problems.append(f"{path}: the last frame record (byte {offset}) was cut short "
                                f"and is ignored")
                break
            fields = FRAME_HEADER.unpack(head)
            if fields[0] != FRAME_MAGIC:
                raise RecordingError(f"{path}: byte {offset} does not start a frame record "
                                     f"(corrupt file)")
            n = fields[-1]
            if offset + FRAME_HEADER.size + n > size:
                problems.append(f"{path}: the last frame record (byte {offset}, seq "
                                f"{fields[1]}) was cut short and is ignored")
                break
            out[fields[1]] = (offset, fields)
            offset += FRAME_HEADER.size + n
            f.seek(offset)
    return out, problems


def open_recording(folder) -> Recording:
    """Open a recording folder, complete or cut short; RecordingError names what is wrong."""
    folder = Path(folder)
    if not folder.is_dir():
        raise RecordingError(f"{folder}: no such recording folder")
    meta_path = folder / META
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RecordingError(f"{meta_path}: missing (the flight never started, or not a "
                             f"recording folder)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{meta_path}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise RecordingError(f"{meta_path}: format {meta.get('format') if isinstance(meta, dict) else None!r}, "
                             f"expected {FORMAT!r}")
    rows, problems = read_table(folder / TABLE)
    frames, more = index_frames(folder / FRAMES)
    problems += more
    # Rows whose frame never reached frames.bin (killed in between) end the usable table.
    for i, r in enumerate(rows):
        if r["frame_seq"] is not None and r["frame_seq"] not in frames:
            problems.append(f"{folder / TABLE}: row {i} (step {r['step']}) names frame "
                            f"{r['frame_seq']}, which {folder / FRAMES} does not hold; the "
                            f"table is read up to there")
            rows = rows[:i]
            break
    end = None
    if (folder / END).exists():
        try:
            end = json.loads((folder / END).read_text())
        except json.JSONDecodeError as exc:
            raise RecordingError(f"{folder / END}: not valid JSON ({exc})") from None
    else:
        problems.append(f"{folder}: no {END}: the recording was cut short (read up to the cut)")
    return Recording(folder, meta, rows, frames, end is not None, problems, end)
