"""``groundstation replay DIR``: the flow pipeline and the laws again, on a recorded flight.

What a replay is.  The recorded frames go through the flow pipeline again and the flow
laws (climb, hover 4.29, landing 4.30, gain-scheduled) and the thrust-vector stage (4.31)
run again on the result, step by step, exactly as :class:`groundstation.flight.FlightLoop`
ran them; the attitude and the sonar come from the recorded telemetry (the ``.tlog``: the
client's attitude buffer is rebuilt message by message, to exactly the messages the
client had heard at each step, column ``n_rx`` of ``flight.csv`` anchored by
``rx_anchor.hex``); the mission -- phase, which law, the heading held -- comes from the
table.  It is open loop: the vehicle moved as it was flown, so a replay with other gains
says what those gains would have *commanded* on that flight's data, not how the flight
would have gone.  Offline (no link, no clock) and deterministic: the same recording and
options give the same numbers, faster than real time.

The report lists, over the steps that computed a setpoint in the flight or in the
replay: how many are bit-identical, the largest differences in the thrust vector u (N),
the thrust (N) and the attitude setpoint (deg, the angle between the two quaternions),
where the first difference is, and steps that had a setpoint in one and not the other
(the replayed flow invalid where the flown one was valid, with the reason).  It also
checks the telemetry reconstruction against what the flight recorded (the attitude
handed to the pipeline, the sonar height used): a replay whose inputs differ from the
flight's says so.

``--gains FILE`` (FlowGains TOML), ``--flow FILE`` (FlowParams TOML) and ``--flow-set
KEY=VALUE`` change what is replayed; ``--rerun save:FILE.rrd`` writes the Rerun view of
the replay; ``--out FILE.csv`` the replayed rows next to the flown ones; ``--json`` one
summary line.  A recording cut short (the process was killed) replays up to the cut: the
last step whose frame, row and telemetry all reached the disk.
"""
from __future__ import annotations

import dataclasses

import csv
import json
import math
import sys
import time
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from flightmath.camera import CameraParams
from flightmath.mavlink_codec import make_codec
from flightmath.params import from_dict, load
from flightmath.vehicle import Vehicle

from .control.flow_control import FlowControlState, FlowGains, height_scale, scheduled_landing_gain
from .flight.control import ControlContext, ControlState, bridge, flow_setpoint
from .flight.closing import ClosingSpeed
from .flight.perceive import FlowAttitude, feed_closing, flow_attitude, sonar_height_m
from .flow.pipeline import FlowParams, FlowPipeline
from .link.telemetry import AttitudeBuffer
from .link.tlog import mavlink_packet_length
from .mission import Law, MissionParams
from .record import ANCHOR, Recording, RecordingError, open_recording


# -- the recorded telemetry -------------------------------------------------------------------
def read_tlog_tolerant(path) -> tuple[list[tuple[int, bytes]], str | None]:
    """``[(t_unix_us, packet)]`` and a problem (a record cut short at the end, or a corrupt
    one: everything before it is kept) or None."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise RecordingError(f"{path}: missing (a recording holds its tlog)") from None
    out, i = [], 0
    while i < len(data):
        if i + 11 > len(data):
            return out, f"{path}: the last record (byte {i}) was cut short and is ignored"
        try:
            n = mavlink_packet_length(data, i + 8)
        except ValueError:
            return out, f"{path}: byte {i + 8} does not start a MAVLink packet; read up to there"
        if i + 8 + n > len(data):
            return out, f"{path}: the last packet (byte {i + 8}) was cut short and is ignored"
        out.append((int.from_bytes(data[i:i + 8], "big"), data[i + 8:i + 8 + n]))
        i += 8 + n
    return out, None


class RecordedTelemetry:
    """The messages the client received, in order, and the client-side state rebuilt from
    them up to any message count: the attitude buffer (ATTITUDE_QUATERNION from the target,
    as ``VehicleClient._on_attitude``) and the newest message of each type (as
    ``VehicleClient.latest``)."""

    def __init__(self, rec: Recording):
        m = rec.meta
        records, self.problem = read_tlog_tolerant(rec.tlog_path)
        codec = make_codec(255, 0)
        own = (m["system_id"], m["component_id"])
        self.target = (m["target_system"], m["target_component"])
        self.rx: list = []
        self.tx: list = []
        for t_us, packet in records:
            for msg in codec.parse_buffer(packet) or []:
                if msg.get_type() == "BAD_DATA":
                    continue
                src = (msg.get_srcSystem(), msg.get_srcComponent())
                (self.tx if src == own else self.rx).append((t_us, msg))
        self.offset = 0
        anchor_path = rec.folder / ANCHOR
        if anchor_path.exists():
            try:
                anchor = bytes.fromhex(anchor_path.read_text().strip())
            except ValueError:
                raise RecordingError(f"{anchor_path}: not hexadecimal") from None
            hit = next((i for i, (_, msg) in enumerate(self.rx)
                        if bytes(msg.get_msgbuf()) == anchor), None)
            if hit is None:
                raise RecordingError(f"{anchor_path}: its packet is not in {rec.tlog_path} "
                                     f"(tlog and table from different flights?)")
            self.offset = hit
        self.buffer = AttitudeBuffer(capacity=int(m.get("telemetry_capacity", 256)))
        self.latest: dict = {}
        self.fed = 0

    def available(self, n_rx: int) -> bool:
        return self.offset + n_rx <= len(self.rx)

    def feed_to(self, n_rx: int) -> None:
        """The client's state once it had heard ``n_rx`` messages since the recorder started."""
        end = self.offset + n_rx
        while self.fed < end:
            _, msg = self.rx[self.fed]
            kind = msg.get_type()
            self.latest[kind] = msg
            if kind == "ATTITUDE_QUATERNION" and (msg.get_srcSystem(),
                                                  msg.get_srcComponent()) == self.target:
                self.buffer.add_message(msg)
            self.fed += 1

    # what the flow attitude (groundstation.flight.perceive) asks of its client
    def rate_increment_vehicle_s(self, t0: float, t1: float):
        return self.buffer.rate_increment(t0, t1)

    def statustexts(self) -> list[tuple[float, int, str]]:
        """``[(t_vehicle_s or NaN, severity, text)]`` of every STATUSTEXT received, with the
        vehicle time of the newest ATTITUDE_QUATERNION before it."""
        out, t = [], math.nan
        for _, msg in self.rx:
            kind = msg.get_type()
            if kind == "ATTITUDE_QUATERNION":
                t = msg.time_boot_ms * 1e-3
            elif kind == "STATUSTEXT":
                text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii", "replace")
                out.append((t, msg.severity, text))
        return out


class _Prefetch:
    """The recording's frames decoded one ahead on a worker thread (cv2 lets go of the GIL
    while it decodes), so decoding overlaps the pipeline's tracking."""

    def __init__(self, rec: Recording, seqs):
        from concurrent.futures import ThreadPoolExecutor
        self.rec, self.seqs = rec, list(seqs)
        self.pool = ThreadPoolExecutor(1)
        self.pending: dict = {}
        self.i = 0

    def get(self, seq):
        while self.i < len(self.seqs) and len(self.pending) < 2:
            s = self.seqs[self.i]
            self.pending[s] = self.pool.submit(self.rec.image, s)
            self.i += 1
        fut = self.pending.pop(seq, None)
        if fut is None:                    # not in the planned order: decode it here
            return self.rec.image(seq)
        return fut.result()

    def close(self):
        self.pool.shutdown(wait=True, cancel_futures=True)


# -- options ----------------------------------------------------------------------------------
def flow_params_with(base: dict, flow_file: str | None, settings: list[str]) -> FlowParams:
    """The recorded FlowParams, then a FlowParams TOML file's keys, then ``KEY=VALUE``s."""
    data = dict(base)
    if flow_file:
        try:
            data.update(tomllib.loads(Path(flow_file).read_text()))
        except FileNotFoundError:
            raise ValueError(f"--flow {flow_file}: file not found") from None
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"--flow {flow_file}: {exc}") from None
    for item in settings or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--flow-set {item!r}: expected KEY=VALUE")
        try:
            data[key.strip()] = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            data[key.strip()] = value.strip()         # a bare word: a string option
    return from_dict(data, FlowParams, source="replay flow options")


# -- the replay -------------------------------------------------------------------------------
@dataclass
class ReplayResult:
    rows: list                      # per replayed step: flown vs replayed
    summary: dict
    problems: list = field(default_factory=list)


def _angle_deg(q0, q1) -> float:
    d = abs(float(np.dot(q0, q1)) / (np.linalg.norm(q0) * np.linalg.norm(q1)))
    return math.degrees(2.0 * math.acos(min(1.0, d)))


def _vec(r: dict, names) -> np.ndarray | None:
    vals = [r[n] for n in names]
    return None if any(v is None for v in vals) else np.array(vals, dtype=float)


INPUTS = ("auto", "tlog", "table")


def replay(folder, *, gains: FlowGains | None = None, flow: FlowParams | None = None,
           telemetry=None, inputs: str = "auto") -> ReplayResult:
    """Replay the recording in ``folder`` (see the module docstring).  ``gains``/``flow``
    None: as flown.  ``telemetry``: a RerunTelemetry to draw the replay into.

    ``inputs``: where the attitude handed to the pipeline and the sonar height handed to
    the laws come from: ``tlog`` rebuilt from the tlog (exact for a lockstep recording);
    ``table`` the values the flight recorded in flight.csv (exact always: in real time a
    message can arrive between the flight's lookup and the end of its step, so the tlog
    count is a message or two late); ``auto``: tlog for lockstep recordings, table
    otherwise.  The other source is compared with it either way."""
    if inputs not in INPUTS:
        raise ValueError(f"inputs must be one of {', '.join(INPUTS)}, got {inputs!r}")
    start = time.perf_counter()
    rec = open_recording(folder)
    m = rec.meta
    src = str(rec.folder / "meta.json")
    camera = from_dict(m["camera"], CameraParams, source=src, prefix="camera.")
    vehicle = from_dict(m["vehicle"], Vehicle, source=src, prefix="vehicle.")
    mission = from_dict(m["mission"], MissionParams, source=src, prefix="mission.")
    flown_gains = from_dict(m["gains"], FlowGains, source=src, prefix="gains.")
    flown_flow = from_dict(m["flow"], FlowParams, source=src, prefix="flow.")
    gains = gains or flown_gains
    flow = flow or flown_flow
    if inputs == "auto":
        inputs = "tlog" if m.get("lockstep") else "table"
    tel_in = RecordedTelemetry(rec)
    if telemetry is not None and hasattr(telemetry, "configure"):
        telemetry.configure(gains=gains)
    problems = list(rec.problems) + ([tel_in.problem] if tel_in.problem else [])
    pipeline = FlowPipeline(camera, flow)
    lag = float(m.get("attitude_lag_s", 0.0))
    ctx = ControlContext(vehicle, gains, mission, math.radians(float(m["max_tilt_deg"])))
    att_err = []          # reconstruction check: rebuilt vs recorded attitude to the pipeline
    sonar_err = []
    wanted = [r["frame_seq"] for r in rec.rows if r["frame_seq"] is not None
              and (r["pipeline"] or telemetry is not None)]
    frames = _Prefetch(rec, wanted)
    try:
        out, cut_at = _steps(rec, tel_in, frames, pipeline, lag, ctx, telemetry, inputs,
                             problems, att_err, sonar_err)
    finally:
        frames.close()
    wall = time.perf_counter() - start
    summary = _summarise(out, rec, wall, att_err, sonar_err, cut_at, gains != flown_gains,
                         flow != flown_flow)
    summary["inputs"] = inputs
    if telemetry is not None and hasattr(telemetry, "status_text"):
        for t, sev, text in tel_in.statustexts():
            if t == t:
                telemetry.status_text(t, sev, text)
    return ReplayResult(out, summary, problems)


def _steps(rec, tel_in, frames, pipeline, lag, ctx, telemetry, inputs, problems, att_err,
           sonar_err):
    """The flight loop's per-frame work again, step by step (see :func:`replay`): the
    loop's own perceive and control functions on the recorded telemetry and frames."""
    cs = ControlState()
    closing = ClosingSpeed()
    flow_att = None
    prev_law = None
    out = []
    cut_at = None
    for r in rec.rows:
        image = None
        if not tel_in.available(r["n_rx"]):
            cut_at = r["step"]
            problems.append(f"{rec.tlog_path}: ends before step {r['step']} (it needs "
                            f"{r['n_rx']} received messages, the tlog holds "
                            f"{len(tel_in.rx) - tel_in.offset}); replayed up to there")
            break
        tel_in.feed_to(r["n_rx"])
        est = None
        q_flow = None
        if r["pipeline"]:
            att = tel_in.buffer.at_vehicle_time(r["t_frame_s"] + lag)
            recorded_q = _vec(r, ("qf_w", "qf_x", "qf_y", "qf_z"))
            if att is None and inputs == "tlog":
                problems.append(f"step {r['step']}: no attitude at {r['t_frame_s']:.3f} s in "
                                f"the tlog; the recorded one is used")
            q_rebuilt = None
            if att is not None:
                dq = None if flow_att is None else \
                    tel_in.buffer.rate_increment(flow_att.t_vehicle_s, r["t_frame_s"])
                q_rebuilt = flow_attitude(flow_att, dq, att[0], r["t_frame_s"]).q
            q_flow = recorded_q if inputs == "table" or q_rebuilt is None else q_rebuilt
            flow_att = FlowAttitude(q_flow, r["t_frame_s"])
            if q_rebuilt is not None:
                att_err.append(_angle_deg(q_rebuilt, recorded_q))
            image = frames.get(r["frame_seq"])
            est = pipeline.process(image, r["t_frame_s"], q_flow)
        elif r["frame_seq"] is not None and telemetry is not None:
            image = frames.get(r["frame_seq"])
        feed_closing(closing, tel_in.latest.get("DISTANCE_SENSOR"), est)   # as the Perceiver
        law = None if r["law"] is None else Law(r["law"])
        if law is not None and prev_law is None:       # as the control stage's FLOW command
            cs = replace(cs, ctrl=FlowControlState(np.zeros(3)))
        prev_law = law
        cs = replace(cs, law=law, yaw_hold_rad=r["yaw_hold_rad"])
        valid = bool(est is not None and est.valid)
        u = sp = None
        h = math.nan
        if r["on_flow"] and valid:
            h = sonar_height_m(tel_in.latest.get("DISTANCE_SENSOR"))
            flown_h = math.nan if r["sonar_h_m"] is None else r["sonar_h_m"]
            if r["u_x"] is not None and (flown_h == flown_h or h == h):
                sonar_err.append(abs(flown_h - h) if flown_h == flown_h and h == h else math.inf)
            if inputs == "table" and r["u_x"] is not None:
                h = flown_h                  # the height the flight's law was given
            cs, u, sp = flow_setpoint(cs, est, h, ctx)
        elif r["on_flow"] and cs.last_w is not None and r["t_frame_s"] is not None:
            # A loss of flow bridged as the control stage does (flight.control.bridge).
            h = sonar_height_m(tel_in.latest.get("DISTANCE_SENSOR"))
            if inputs == "table" and r["sonar_h_m"] is not None:
                h = r["sonar_h_m"]
            rate = closing.rate_m_s()
            if inputs == "table" and r["sonar_rate_m_s"] is not None:
                rate = r["sonar_rate_m_s"]
            bridged = bridge(cs.last_w, r["t_frame_s"], h, rate)
            if bridged is not None:
                cs, u, sp = flow_setpoint(cs, bridged, h, ctx)
                if est is not None:           # compared as the flow the law ran on
                    est = dataclasses.replace(est, w_ned=bridged.w_ned)
        row = _compare(r, est, u, sp, cs.ctrl, ctx.gains, law, h, cs.odo, cs.odo_h0_m)
        out.append(row)
        if telemetry is not None:
            _draw(telemetry, r, row, image if r["frame_seq"] is not None else None, est)
    return out, cut_at


def _compare(r, est, u, sp, ctrl, gains, law, h, odo, odo_h0) -> dict:
    """One step: flown (from the table) and replayed, and their difference."""
    flown_u = _vec(r, ("u_x", "u_y", "u_z"))
    flown_q = _vec(r, ("sp_qw", "sp_qx", "sp_qy", "sp_qz"))
    row = {"step": r["step"], "t_s": r["est_t_s"] if est is None else est.t_s,
           "phase": r["phase"], "law": law,
           "flown_valid": r["flow_valid"], "replay_valid": bool(est is not None and est.valid),
           "replay_reason": None if est is None else est.reason,
           "flown_w": _vec(r, ("w_x", "w_y", "w_z")),
           "replay_w": None if est is None or est.w_ned is None else np.array(est.w_ned),
           "replay_n_inliers": None if est is None else est.n_inliers,
           "flown_u": flown_u, "replay_u": u, "flown_q": flown_q,
           "replay_q": None if sp is None else np.array(sp.q),
           "flown_thrust_n": r["thrust_n"], "replay_thrust_n": None if sp is None else sp.thrust_n,
           "replay_tilt_clamped": None if sp is None else sp.tilt_clamped,
           "replay_thrust_clamped": None if sp is None else sp.thrust_clamped,
           "replay_int": np.array(ctrl.integral), "sonar_h_m": h,
           "replay_height_scale": height_scale(gains, h) if sp is not None else None,
           "replay_k_h_1_s": scheduled_landing_gain(gains, h) if sp is not None and law == "land"
           else None,
           "replay_flow_h_m": odo_h0 * odo.h_ratio if odo is not None and odo_h0 == odo_h0
           else None}
    if flown_u is not None and u is not None:
        row["identical"] = bool(np.array_equal(flown_u, u) and np.array_equal(flown_q, sp.q)
                                and r["thrust_n"] == sp.thrust_n)
        row["du_n"] = float(np.max(np.abs(u - flown_u)))
        row["dthrust_n"] = abs(sp.thrust_n - r["thrust_n"])
        row["dangle_deg"] = _angle_deg(sp.q, flown_q)
    return row


def _summarise(rows, rec, wall_s, att_err, sonar_err, cut_at, gains_changed, flow_changed):
    both = [r for r in rows if "identical" in r]
    flown_only = [r for r in rows if r["flown_u"] is not None and r["replay_u"] is None]
    replay_only = [r for r in rows if r["flown_u"] is None and r["replay_u"] is not None]
    differ = [r for r in both if not r["identical"]]
    steps = {r["step"] for r in rows}
    t = [r["t_host_s"] for r in rec.rows if r["step"] in steps and r["t_host_s"] is not None]
    sim_s = (max(t) - min(t)) if len(t) > 1 else 0.0     # the flight's own clock

    def worst(key):
        if not both:
            return None
        r = max(both, key=lambda r: r[key])
        return {"value": r[key], "step": r["step"], "t_s": r["t_s"], "phase": r["phase"]}
    reasons: dict[str, int] = {}
    for r in flown_only:
        key = (r["replay_reason"] or "no estimate").split(" (")[0]
        reasons[key] = reasons.get(key, 0) + 1
    per_phase: dict[str, dict] = {}
    for r in both:
        p = per_phase.setdefault(r["phase"], {"setpoints": 0, "identical": 0, "max_du_n": 0.0,
                                              "max_dangle_deg": 0.0})
        p["setpoints"] += 1
        p["identical"] += int(r["identical"])
        p["max_du_n"] = max(p["max_du_n"], r["du_n"])
        p["max_dangle_deg"] = max(p["max_dangle_deg"], r["dangle_deg"])
    return {
        "recording": str(rec.folder), "complete": rec.complete, "steps": len(rows),
        "cut_at_step": cut_at, "gains_changed": gains_changed, "flow_options_changed": flow_changed,
        "setpoints_flown": sum(r["flown_u"] is not None for r in rows),
        "setpoints_replayed": sum(r["replay_u"] is not None for r in rows),
        "setpoints_compared": len(both), "identical": len(both) - len(differ),
        "differ": len(differ), "first_difference_step": differ[0]["step"] if differ else None,
        "first_difference_t_s": differ[0]["t_s"] if differ else None,
        "max_du_n": worst("du_n"), "max_dthrust_n": worst("dthrust_n"),
        "max_dangle_deg": worst("dangle_deg"),
        "rms_du_n": float(np.sqrt(np.mean([r["du_n"] ** 2 for r in both]))) if both else None,
        "flown_only": len(flown_only), "flown_only_reasons": reasons,
        "replay_only": len(replay_only), "per_phase": per_phase,
        "input_attitude_max_diff_deg": max(att_err) if att_err else None,
        "input_sonar_max_diff_m": max(sonar_err) if sonar_err else None,
        "flight_span_s": round(sim_s, 3), "replay_wall_s": round(wall_s, 3),
        "speed_vs_real_time": round(sim_s / wall_s, 2) if wall_s > 0 and sim_s > 0 else None,
    }


def _draw(tel, r, row, image, est) -> None:
    """The replay into the same Rerun view as a live flight."""
    t = row["t_s"] if row["t_s"] is not None else r["frame_t_vehicle_s"]
    if t is None:
        return
    tel.phase(t, r["phase"])
    if image is not None:
        tel.frame(t, image, getattr(est, "points_px", None), getattr(est, "next_points_px", None))
    if est is not None:
        tel.flow(t, est.w_ned, est.valid, est.n_inliers, est.residual_rms_px)
    if row["replay_u"] is not None:
        tel.setpoint(t, row["replay_u"], row["replay_q"], row["replay_thrust_n"])
    q = _vec(r, ("att_qw", "att_qx", "att_qy", "att_qz"))
    if q is not None:
        tel.attitude(t, q)
    sonar = r["sonar_m"]
    tel.heights(t, sonar_m=sonar, flow_m=row["replay_flow_h_m"])
    replayed = dict(r)
    # the tuning panels show the replayed law, the firmware state as flown
    replayed.update({"flow_valid": row["replay_valid"], "reason": row["replay_reason"],
                     "n_inliers": row["replay_n_inliers"]})
    if est is not None:
        replayed.update(n_tracked=est.n_tracked, residual_px=est.residual_rms_px,
                        condition=est.condition, texture=est.texture, est_t_s=est.t_s)
    for k, names in (("replay_u", ("u_x", "u_y", "u_z")), ("replay_int", ("int_x", "int_y", "int_z"))):
        v = row[k] if row["replay_u"] is not None else (None, None, None)
        replayed.update(dict(zip(names, v)))
    replayed.update(thrust_n=row["replay_thrust_n"], height_scale=row["replay_height_scale"],
                    k_h_1_s=row["replay_k_h_1_s"], tilt_clamped=row["replay_tilt_clamped"],
                    thrust_clamped=row["replay_thrust_clamped"], flow_h_m=row["replay_flow_h_m"])
    if row["replay_w"] is not None:
        replayed.update(w_x=row["replay_w"][0], w_y=row["replay_w"][1], w_z=row["replay_w"][2])
    else:
        replayed.update(w_x=None, w_y=None, w_z=None)
    if hasattr(tel, "take"):
        tel.take(replayed, None)


# -- output -----------------------------------------------------------------------------------
def write_rows(path, rows) -> None:
    """The replayed rows next to the flown ones, as CSV."""
    cols = ["step", "t_s", "phase", "law", "flown_valid", "replay_valid", "replay_reason",
            "identical", "du_n", "dthrust_n", "dangle_deg", "sonar_h_m"]
    vec = [("flown_w", "xyz"), ("replay_w", "xyz"), ("flown_u", "xyz"), ("replay_u", "xyz"),
           ("flown_q", "wxyz"), ("replay_q", "wxyz")]
    head = cols + [f"{n}_{a}" for n, axes in vec for a in axes] + ["flown_thrust_n",
                                                                   "replay_thrust_n"]
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(head)
        for r in rows:
            cells = [r.get(c) for c in cols]
            for n, axes in vec:
                v = r[n]
                cells += [None] * len(axes) if v is None else [float(x) for x in v]
            cells += [r["flown_thrust_n"], r["replay_thrust_n"]]
            w.writerow(["" if c is None else repr(c) if isinstance(c, float) else c
                        for c in cells])


def format_summary(s: dict, problems: list) -> str:
    lines = [f"replay of {s['recording']}"
             + ("" if s["complete"] else " (cut short: replayed up to the cut)"),
             f"  steps {s['steps']}, flight span {s['flight_span_s']} s, replay "
             f"{s['replay_wall_s']} s ({s['speed_vs_real_time']}x real time)",
             f"  changed: gains {'yes' if s['gains_changed'] else 'no'}, flow options "
             f"{'yes' if s['flow_options_changed'] else 'no'}; attitude and sonar from the "
             f"{s['inputs']}",
             f"  setpoints: flown {s['setpoints_flown']}, replayed {s['setpoints_replayed']}, "
             f"compared {s['setpoints_compared']}: identical {s['identical']}, differ "
             f"{s['differ']}"]
    if s["differ"]:
        lines.append(f"  first difference at step {s['first_difference_step']} "
                     f"(t {s['first_difference_t_s']:.3f} s)")
        for key, unit in (("max_du_n", "N"), ("max_dthrust_n", "N"), ("max_dangle_deg", "deg")):
            w = s[key]
            lines.append(f"  {key[4:]:<10} max {w['value']:.4g} {unit} at step {w['step']} "
                         f"(t {w['t_s']:.3f} s, {w['phase']})")
        lines.append(f"  u difference rms {s['rms_du_n']:.4g} N")
        for phase, p in s["per_phase"].items():
            lines.append(f"    {phase:<8} {p['setpoints']:5d} setpoints, {p['identical']:5d} "
                         f"identical, max du {p['max_du_n']:.4g} N, max angle "
                         f"{p['max_dangle_deg']:.4g} deg")
    if s["flown_only"]:
        lines.append(f"  {s['flown_only']} steps had a setpoint in flight but none in the "
                     f"replay: {s['flown_only_reasons']}")
    if s["replay_only"]:
        lines.append(f"  {s['replay_only']} steps have a setpoint in the replay but had none "
                     f"in flight (the flown flow was invalid there)")
    a, b = s["input_attitude_max_diff_deg"], s["input_sonar_max_diff_m"]
    lines.append(f"  tlog-rebuilt inputs vs the table's: attitude max "
                 f"{'-' if a is None else f'{a:.3g}'} deg, sonar max "
                 f"{'-' if b is None else f'{b:.3g}'} m")
    lines += [f"  note: {p}" for p in problems]
    return "\n".join(lines)


def _json_safe(v):
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    return v


def main(args) -> int:
    """Exit 0: replayed; 2: the recording or an option is unusable."""
    tel = None
    try:
        gains = load(Path(args.gains), FlowGains) if args.gains else None
        rec_meta = open_recording(args.folder).meta
        flow = None
        if args.flow or args.flow_set:
            flow = flow_params_with(rec_meta["flow"], args.flow, args.flow_set)
        if args.rerun:
            from .telemetry import RerunTelemetry, parse_target
            parse_target(args.rerun)
            camera = from_dict(rec_meta["camera"], CameraParams, source="meta.json")
            tel = RerunTelemetry(args.rerun, application_id="flowland-replay", camera=camera)
        result = replay(args.folder, gains=gains, flow=flow, telemetry=tel, inputs=args.inputs)
    except (RecordingError, ValueError, OSError, KeyError) as exc:
        msg = f"missing field {exc}" if isinstance(exc, KeyError) else str(exc)
        print(f"groundstation replay: {msg}", file=sys.stderr)
        return 2
    finally:
        if tel is not None:
            tel.close()
    if args.out:
        write_rows(args.out, result.rows)
    if args.json:
        print(json.dumps(_json_safe({**result.summary, "problems": result.problems})))
    else:
        print(format_summary(result.summary, result.problems))
    return 0


def add_arguments(p) -> None:
    p.add_argument("folder", metavar="DIR", help="a recording (groundstation sitl/run --record)")
    p.add_argument("--gains", default=None, metavar="FILE",
                   help="FlowGains TOML to replay with instead of the flown gains")
    p.add_argument("--flow", default=None, metavar="FILE",
                   help="FlowParams TOML: flow pipeline options over the flown ones")
    p.add_argument("--flow-set", action="append", default=[], metavar="KEY=VALUE",
                   help="one flow pipeline option, e.g. estimator=\"cap\" or min_inliers=60")
    p.add_argument("--inputs", default="auto", choices=INPUTS,
                   help="attitude and sonar from the tlog (rebuilt), the table (as the flight "
                        "had them) or auto: tlog for lockstep recordings, table otherwise")
    p.add_argument("--rerun", default=None, metavar="spawn|connect[:ADDR]|save:PATH.rrd",
                   help="draw the replay into the Rerun view")
    p.add_argument("--out", default=None, metavar="FILE.csv",
                   help="write the replayed rows next to the flown ones")
    p.add_argument("--json", action="store_true", help="print one JSON summary line")
