"""Live flight telemetry to Rerun, on a ``vehicle_time`` timeline (issue 5).

``--rerun spawn|connect|connect:ADDR|save:PATH.rrd`` picks the sink (:func:`parse_target`);
:class:`RerunTelemetry` owns its *own* :class:`rerun.RecordingStream` (never the global one), so
tests and several recorders in one process do not interfere.

Every method takes the vehicle time ``t_vehicle_s`` (s since vehicle boot, as the telemetry
carries it) first and stamps what it logs on the ``vehicle_time`` duration timeline; Rerun's
automatic ``log_time``/``log_tick`` timelines are switched off, so vehicle time is the only
clock in the recording (host time would mix the link delay into every plot).  Rerun keeps
the current time per thread, so setting it in every call also makes the methods safe to call
from the link thread and the flight loop alike.

The default blueprint (:func:`tuning_blueprint`) is laid out for tuning, four tabs: *flight*
(camera, 3-D world, w against w*, heights with the ideal descent, roll and pitch estimate
against setpoint, thrust, the mission and firmware texts), *control* (thrust, integral terms,
saturation, thrust fraction, the gain schedule, yaw), *flow quality* (camera, points, residual,
validity, conditioning, why frames were invalid) and *vehicle & link* (motors, latency,
bytes/s, loss, RTT, bad data, armed, phase, the firmware's mode and status texts).  Every time
series view lists its entities explicitly (:data:`PLOTS`) and holds one unit only
(:data:`UNITS`; tests/groundstation/test_rerun_log.py checks the saved blueprint).

Entity layout::

    camera/image                 the camera frame (JPEG, or raw grey with jpeg_quality=None)
    camera/image/points          tracked points (Points2D, px, earlier frame)
    camera/image/flow            flow vectors (Arrows2D) from the points to the later-frame
                                 points, scaled by ``flow_arrow_scale`` (default x5: one
                                 frame's motion is a pixel or two, invisible unscaled)
    flow/w/{x,y,z}               w = (v - v_t)/d, NED, 1/s (only when valid)
    flow/w_star                  w* of (4.30), 1/s, in LAND
    flow/valid, flow/inliers, flow/tracked, flow/residual_px, flow/condition
    flow/reason                  TextLog: why a frame was invalid (on change of reason)
    control/integral/{x,y,z}     kI int(w) dt, N (the integral's contribution to u)
    control/saturation/{tilt,thrust}   1 while that clamp of (4.31) acts
    control/thrust_frac          thrust setpoint as a fraction of the maximum
    gains/height_scale           hover gain factor min(1, h/h_ref)
    gains/k_h                    landing gain k(h), 1/s
    height/ideal                 h0 e^(-w* t) from the start of LAND (h0: the sonar then), m
    latency/frame_ms             capture to the loop's answer, ms
    vehicle/mode                 TextLog of the firmware's mode, on change; vehicle/armed 0/1
    vehicle/status               TextLog of the firmware's STATUSTEXTs (level from severity)
    attitude/true/{roll,pitch,yaw}_deg   SITL truth
    world/deck                   the deck as a box (SITL: where the truth says it is)
    world/trail                  the last 10 s of the vehicle's position (LineStrips3D)
    world/vehicle/camera         the camera: Pinhole (intrinsics) on its mount, with every
                                 ``pinhole_image_every``-th image
    control/u/{x,y,z}            thrust vector u = T R e3 (N, NED) from the flow law
    control/thrust_n             T_d
    control/setpoint/{roll,pitch,yaw}_deg   Z-Y-X Euler angles of q_d
    attitude/{roll,pitch,yaw}_deg           the same of the estimated attitude
    height/{sonar,flow,true}     m
    position/{est,true}/{x,y,z}  m, NED
    motors/{1..4}                PWM us (rotor numbering of flightmath.vehicle)
    link/{loss,rx_Bps,tx_Bps,rtt_ms,bad_data}
    mission/phase                TextLog of the phase name, on change
    mission/phase_index          PHASE_INDEX[name] (order of groundstation.mission.Phase; -1
                                 for a name not in it)
    world                        ViewCoordinates FRD (NED: x north, y east, z down), static
    world/vehicle                Transform3D: position and attitude body FRD -> NED; the
                                 position is the truth in SITL (inertial NED, the deck moves)
                                 and the flow estimate otherwise (relative to the start,
                                 the deck at the origin)
    world/vehicle/model/*        quadrotor "+" model (static): arms, rotor rings, front red
    world/vehicle/thrust         Arrows3D of the thrust force -T_d R(q_d) e3 (up when level),
                                 ``thrust_arrow_m_per_n`` metres per newton; this entity
                                 carries the inverse attitude, so its vector is in NED axes
    world/position/{est,true}    Points3D, in the 3-D view's frame (the deck-relative
                                 positions moved by where the deck is)

RTT: in lockstep the ground station's clock stands still while a packet crosses, so the
measured RTT is exactly 0; it is not plotted then (an RTT of 0 would read as a perfect link).

Cost (one core, benchmarks/bench_rerun_log.py): ~0.6-0.8 ms a tick for all the scalars,
points, arrows and transforms (see :class:`_Sender`), plus ~0.6 ms to JPEG-encode a
640x480 grey frame (40 kB at quality 50, 1 MB/s at 25 Hz); ``image_every`` logs only
every Nth image when that matters.

Sinks: ``connect`` blocks up to ~5 s at start (and at close) when no viewer listens: that is
Rerun's connection timeout.  ``spawn`` starts the ``rerun`` viewer from the rerun-sdk package.
"""
from __future__ import annotations

import collections
import logging
import math
import uuid
from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from flightmath import quaternion as quat
from flightmath.quaternion import unit_or_none

from ..mission import Phase

_log = logging.getLogger(__name__)

TIMELINE = "vehicle_time"
DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
DEFAULT_PORT = 9876
_URL_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")
_USAGE = "--rerun: expected spawn, connect[:ADDR] or save:PATH.rrd"

#: Phase name -> the value logged at ``mission/phase_index`` (the order of ``Phase``).
PHASE_INDEX = {p.value: i for i, p in enumerate(Phase)}

_FRONT_RGB = (230, 60, 50)
_ARM_RGB = (170, 170, 170)
_U_RGB = (70, 140, 240)
_THRUST_RGB = (250, 200, 40)
_EST_RGB = (60, 200, 90)
_TRUE_RGB = (240, 240, 240)


# -- target -----------------------------------------------------------------------------------
def parse_target(spec: str) -> tuple[str, str | None]:
    """``--rerun`` value -> ``(kind, arg)``: ``("spawn", None)``, ``("connect", url)`` or
    ``("save", path)``.  Checked up front so a typo fails before the flight, not after it."""
    s = str(spec).strip()
    if s == "spawn":
        return "spawn", None
    if s == "connect":
        return "connect", DEFAULT_CONNECT_URL
    kind, sep, arg = s.partition(":")
    if sep and kind == "connect":
        return "connect", _connect_url(arg, s)
    if sep and kind == "save":
        return "save", _save_path(arg, s)
    raise ValueError(f"{_USAGE}, got {spec!r}")


def _connect_url(addr: str, spec: str) -> str:
    """``rerun+http://host:port/proxy`` as is (what ``connect_grpc`` takes); ``host[:port]``
    made into one, since that is what an operator types."""
    addr = addr.strip()
    if addr.startswith(_URL_SCHEMES):
        rest = addr.split("://", 1)[1]
        if not rest or rest.startswith("/"):
            raise ValueError(f"{_USAGE}, got {spec!r} (no host in the URL)")
        host_port, slash, path = rest.partition("/")
        if not slash:
            return addr + "/proxy"
        if path.rstrip("/") != "proxy":
            raise ValueError(f"{_USAGE}, got {spec!r} (the URL's path must be /proxy)")
        return addr
    host, colon, port = addr.rpartition(":") if ":" in addr else (addr, "", "")
    if not colon:
        host, port = addr, str(DEFAULT_PORT)
    if not host or "/" in host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{_USAGE}, got {spec!r} (ADDR is host[:port] or "
                         f"rerun+http://host:port/proxy)")
    return f"rerun+http://{host}:{int(port)}/proxy"


def _save_path(path: str, spec: str) -> str:
    """The ``.rrd`` path, its folder checked now: Rerun would only fail once logging started."""
    if not path or not path.endswith(".rrd"):
        raise ValueError(f"{_USAGE}, got {spec!r} (PATH must end in .rrd)")
    folder = Path(path).parent
    if not folder.is_dir():
        raise ValueError(f"{_USAGE}, got {spec!r} (folder {str(folder)!r} does not exist)")
    return path


# -- geometry helpers -------------------------------------------------------------------------
def xyzw(q_wxyz) -> np.ndarray:
    """Scalar-first (ours, MAVLink's) -> scalar-last (Rerun's, scipy's), normalised."""
    q = np.asarray(q_wxyz, dtype=float).reshape(4)
    return np.array([q[1], q[2], q[3], q[0]]) / np.linalg.norm(q)


def _ring(centre, radius: float, n: int = 24) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * math.pi, n + 1)
    return np.column_stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a),
                            np.full(n + 1, centre[2])])


def vehicle_model(arm_length_m: float, rotor_radius_m: float):
    """``(arms, rings, colours)`` in body FRD: rotors 1 front, 2 left, 3 back, 4 right
    (flightmath.vehicle), rings a little above the arms (-z); the front one red so the
    heading reads at a glance."""
    d = arm_length_m
    tips = np.array([[d, 0, 0], [0, -d, 0], [-d, 0, 0], [0, d, 0]], dtype=float)
    arms = [np.array([[0.0, 0.0, 0.0], tip]) for tip in tips]
    rings = [_ring(tip + [0.0, 0.0, -0.02], rotor_radius_m) for tip in tips]
    colours = [_FRONT_RGB, _ARM_RGB, _ARM_RGB, _ARM_RGB]
    return arms, rings, colours


class _Sender:
    """Temporal rows of a few fixed component kinds, ~5x cheaper than ``rec.log``.

    A tick logs some 35 scalars and a handful of points, arrows and transforms; through
    ``rr.log`` each costs 30-100 us of archetype building and checks, which together exceed
    the ~1 ms a 25 Hz loop can spare.  :meth:`send` hands numpy data converted straight to
    arrow to the call ``rr.log`` itself ends in (``rerun_bindings.log_arrow_msg``), with the
    component descriptors and arrow types taken from Rerun's own archetypes, so the recording
    is the same (the tests read it back, both ways).  That call is not public API: if it is
    missing or fails, ``fallback`` (the same data through ``rr.log``) is used from then on.
    Colours and radii never change, so they are logged once, statically, elsewhere."""

    def __init__(self, rec: "rr.RecordingStream", fast: bool = True):
        self.rec = rec
        self.fast = False
        if not fast:
            return
        try:
            import pyarrow as pa
            import rerun_bindings

            self._pa, self._send = pa, rerun_bindings.log_arrow_msg
            self._native = rec.to_native()
            self._kinds = {}
            prototypes = (
                rr.Scalars(0.0),
                rr.Points2D([[0.0, 0.0]]),
                rr.Arrows2D(origins=[[0.0, 0.0]], vectors=[[0.0, 0.0]]),
                rr.Points3D([[0.0, 0.0, 0.0]]),
                rr.Arrows3D(vectors=[[0.0, 0.0, 0.0]]),
                rr.Transform3D(translation=[0.0, 0.0, 0.0],
                               quaternion=rr.Quaternion(xyzw=[0.0, 0.0, 0.0, 1.0])),
            )
            for proto in prototypes:
                for batch in proto.as_component_batches():
                    descriptor = batch.component_descriptor()
                    self._kinds[str(descriptor)] = (descriptor, batch.as_arrow_array().type)
            self.fast = True
        except Exception:  # noqa: BLE001 - rerun's internals moved: the public path still works
            self.fast = False

    def _arrow(self, kind: str, value):
        descriptor, arrow_type = self._kinds[kind]
        pa = self._pa
        if isinstance(arrow_type, pa.FixedSizeListType):
            flat = np.ascontiguousarray(value, dtype=np.float32).reshape(-1)
            return descriptor, pa.FixedSizeListArray.from_arrays(pa.array(flat), type=arrow_type)
        if isinstance(value, float):
            return descriptor, pa.array([value], type=arrow_type)
        return descriptor, pa.array(np.atleast_1d(np.asarray(value, dtype=np.float64)))

    def send(self, path: str, components: dict, fallback) -> None:
        """``components``: ``{"Points3D:positions": (N, 3) array, ...}``; ``fallback()``
        builds the same as an archetype for ``rr.log``."""
        if self.fast:
            try:
                arrays = dict(self._arrow(k, v) for k, v in components.items())
                self._send(path, components=arrays, static_=False, recording=self._native)
                return
            except Exception:  # noqa: BLE001 - fall back for good, the data still goes out
                self.fast = False
        self.rec.log(path, fallback())

    def scalar(self, path: str, v: float) -> None:
        self.send(path, {"Scalars:scalars": v}, lambda: rr.Scalars(v))


#: Time series view name -> the entities it plots; one unit a view (:data:`UNITS`).
PLOTS = {
    "w against w* (1/s)": ["flow/w/x", "flow/w/y", "flow/w/z", "flow/w_star"],
    "height (m)": ["height/sonar", "height/flow", "height/true", "height/ideal"],
    "roll: estimate, setpoint (deg)": ["attitude/roll_deg", "control/setpoint/roll_deg",
                                       "attitude/true/roll_deg"],
    "pitch: estimate, setpoint (deg)": ["attitude/pitch_deg", "control/setpoint/pitch_deg",
                                        "attitude/true/pitch_deg"],
    "yaw: estimate, setpoint (deg)": ["attitude/yaw_deg", "control/setpoint/yaw_deg",
                                      "attitude/true/yaw_deg"],
    "thrust T_d and u (N)": ["control/thrust_n", "control/u/x", "control/u/y", "control/u/z"],
    "integral kI int w (N)": ["control/integral/x", "control/integral/y", "control/integral/z"],
    "saturation (on/off)": ["control/saturation/tilt", "control/saturation/thrust"],
    "thrust / max": ["control/thrust_frac"],
    "hover gain factor": ["gains/height_scale"],
    "landing gain k(h) (1/s)": ["gains/k_h"],
    "points (count)": ["flow/tracked", "flow/inliers"],
    "residual (px)": ["flow/residual_px"],
    "flow valid (on/off)": ["flow/valid"],
    "conditioning": ["flow/condition"],
    "position (m)": ["position/est/x", "position/est/y", "position/est/z", "position/true/x",
                     "position/true/y", "position/true/z"],
    "motors (PWM us)": ["motors/1", "motors/2", "motors/3", "motors/4"],
    "latency (ms)": ["latency/frame_ms"],
    "link (B/s)": ["link/rx_Bps", "link/tx_Bps"],
    "link loss (fraction)": ["link/loss"],
    "RTT (ms)": ["link/rtt_ms"],
    "bad data (count)": ["link/bad_data"],
    "armed (on/off)": ["vehicle/armed"],
    "phase (index)": ["mission/phase_index"],
}

#: The unit of every plotted entity.
UNITS = {e: unit for unit, names in (
    ("1/s", ["flow/w/x", "flow/w/y", "flow/w/z", "flow/w_star", "gains/k_h"]),
    ("m", ["height/sonar", "height/flow", "height/true", "height/ideal"]
     + [f"position/{w}/{a}" for w in ("est", "true") for a in "xyz"]),
    ("deg", [f"{p}/{a}_deg" for p in ("attitude", "control/setpoint", "attitude/true")
             for a in ("roll", "pitch", "yaw")]),
    ("N", ["control/thrust_n"] + [f"control/{k}/{a}" for k in ("u", "integral") for a in "xyz"]),
    ("flag", ["control/saturation/tilt", "control/saturation/thrust", "flow/valid",
              "vehicle/armed"]),
    ("fraction", ["control/thrust_frac", "link/loss"]),
    ("factor", ["gains/height_scale"]),
    ("count", ["flow/tracked", "flow/inliers", "link/bad_data"]),
    ("px", ["flow/residual_px"]),
    ("condition number", ["flow/condition"]),
    ("us", [f"motors/{i}" for i in range(1, 5)]),
    ("ms", ["latency/frame_ms", "link/rtt_ms"]),
    ("B/s", ["link/rx_Bps", "link/tx_Bps"]),
    ("index", ["mission/phase_index"]),
) for e in names}

#: Legend names and colours of the plotted series (Rerun names a series by its last path
#: element otherwise: "x, y, z" in every legend).
SERIES = {
    "flow/w/x": ("w_x", (31, 119, 180)), "flow/w/y": ("w_y", (255, 127, 14)),
    "flow/w/z": ("w_z", (44, 160, 44)), "flow/w_star": ("w*", (230, 60, 230)),
    "height/sonar": ("sonar", (31, 119, 180)), "height/flow": ("flow odometry", (255, 127, 14)),
    "height/true": ("true", (200, 200, 200)), "height/ideal": ("ideal h0 e^(-w* t)", (230, 60, 230)),
    **{f"attitude/{a}_deg": (f"{a} estimate", (31, 119, 180)) for a in ("roll", "pitch", "yaw")},
    **{f"control/setpoint/{a}_deg": (f"{a} setpoint", (255, 127, 14))
       for a in ("roll", "pitch", "yaw")},
    **{f"attitude/true/{a}_deg": (f"{a} true", (200, 200, 200)) for a in ("roll", "pitch", "yaw")},
    "control/thrust_n": ("T_d", (214, 39, 40)),
    **{f"control/u/{a}": (f"u_{a}", c) for a, c in zip("xyz", ((31, 119, 180), (255, 127, 14),
                                                                (44, 160, 44)))},
    **{f"control/integral/{a}": (f"kI int w_{a}", c)
       for a, c in zip("xyz", ((31, 119, 180), (255, 127, 14), (44, 160, 44)))},
    "control/saturation/tilt": ("tilt clamped", (214, 39, 40)),
    "control/saturation/thrust": ("thrust clamped", (148, 103, 189)),
    "flow/tracked": ("tracked", (31, 119, 180)), "flow/inliers": ("inliers", (44, 160, 44)),
    "link/rx_Bps": ("rx", (31, 119, 180)), "link/tx_Bps": ("tx", (255, 127, 14)),
    **{f"position/est/{a}": (f"est {a}", c) for a, c in zip("xyz", ((31, 119, 180),
                                                                     (255, 127, 14), (44, 160, 44)))},
    **{f"position/true/{a}": (f"true {a}", c) for a, c in zip("xyz", ((120, 170, 210),
                                                                       (250, 190, 130),
                                                                       (140, 210, 140)))},
    **{f"motors/{i}": (f"rotor {i}", None) for i in range(1, 5)},
    "gains/k_h": ("k(h)", (31, 119, 180)), "gains/height_scale": ("min(1, h/h_ref)", (44, 160, 44)),
    "latency/frame_ms": ("capture to answer", (31, 119, 180)),
}

#: Plots whose y range is set for the part a tuner reads: w near hover and landing (the
#: take-off's -1/s would flatten w* and the descent); zoom out in the viewer for the rest.
Y_RANGE = {"w against w* (1/s)": (-0.3, 0.3)}

TEXT_LOGS = {"mission and firmware": ["mission/phase", "vehicle/mode", "vehicle/status"],
             "why frames were invalid": ["flow/reason"]}


def _plot(name: str) -> "rrb.TimeSeriesView":
    axis = rrb.ScalarAxis(range=Y_RANGE[name]) if name in Y_RANGE else None
    return rrb.TimeSeriesView(origin="/", contents=list(PLOTS[name]), name=name, axis_y=axis)


def _texts(name: str) -> "rrb.TextLogView":
    return rrb.TextLogView(origin="/", contents=list(TEXT_LOGS[name]), name=name)


def tuning_blueprint(active_tab: int | str = 0, time_panel=None) -> "rrb.Blueprint":
    """The view laid out for tuning: four tabs, one unit a plot (module docstring);
    ``time_panel`` an ``rrb.TimePanel`` (e.g. a playback speed for screenshots)."""
    camera = rrb.Spatial2DView(origin="camera", name="camera")
    flight = rrb.Horizontal(
        rrb.Vertical(camera, rrb.Spatial3DView(origin="world", name="world"), row_shares=[1, 1]),
        rrb.Vertical(_plot("w against w* (1/s)"), _plot("height (m)"),
                     _plot("roll: estimate, setpoint (deg)"),
                     _plot("pitch: estimate, setpoint (deg)")),
        rrb.Vertical(_plot("thrust T_d and u (N)"), _plot("landing gain k(h) (1/s)"),
                     _texts("mission and firmware")),
        column_shares=[1.1, 1.3, 1.0], name="flight")
    control = rrb.Grid(*(_plot(n) for n in (
        "thrust T_d and u (N)", "integral kI int w (N)", "saturation (on/off)", "thrust / max",
        "hover gain factor", "landing gain k(h) (1/s)", "yaw: estimate, setpoint (deg)",
        "position (m)")), name="control")
    quality = rrb.Horizontal(
        rrb.Vertical(rrb.Spatial2DView(origin="camera", name="camera"),
                     _texts("why frames were invalid")),
        rrb.Vertical(*(_plot(n) for n in ("points (count)", "residual (px)",
                                          "flow valid (on/off)", "conditioning"))),
        name="flow quality")
    vehicle = rrb.Horizontal(
        rrb.Grid(*(_plot(n) for n in ("motors (PWM us)", "latency (ms)", "link (B/s)",
                                      "link loss (fraction)", "RTT (ms)", "bad data (count)",
                                      "armed (on/off)", "phase (index)"))),
        _texts("mission and firmware"), column_shares=[2, 1], name="vehicle & link")
    parts = [rrb.Tabs(flight, control, quality, vehicle, active_tab=active_tab)]
    if time_panel is not None:
        parts.append(time_panel)
    return rrb.Blueprint(*parts, collapse_panels=True)


_default_blueprint = tuning_blueprint

_SEVERITY_LEVEL = {0: "CRITICAL", 1: "CRITICAL", 2: "CRITICAL", 3: "ERROR", 4: "WARN",
                   5: "INFO", 6: "INFO", 7: "DEBUG"}


# -- the recorder -----------------------------------------------------------------------------
class RerunTelemetry:
    """One flight's telemetry to one Rerun sink; see the module docstring for the layout.

    ``target`` is a ``--rerun`` string or the ``(kind, arg)`` of :func:`parse_target`.
    ``image_every`` logs every Nth frame's image (points and flow vectors every frame);
    ``jpeg_quality`` None logs raw grey (300 kB a 640x480 frame, 7.7 MB/s at 25 Hz) instead of
    JPEG.  ``blueprint`` False leaves the viewer's layout alone.  ``fast_log`` False sends
    everything through ``rr.log`` (see :class:`_Sender`).  ``camera`` (a CameraParams; default
    the built-in one) gives the pinhole; ``deck_half_size_m`` the deck box; the tuning panels
    (gains, integrals, saturation, latency, firmware state) come from :meth:`attach`."""

    def __init__(self, target, *, application_id: str = "flowland", recording_id=None,
                 image_every: int = 1, jpeg_quality: int | None = 50,
                 flow_arrow_scale: float = 5.0, thrust_arrow_m_per_n: float = 0.02,
                 arm_length_m: float = 0.27, rotor_radius_m: float = 0.12,
                 blueprint: bool = True, fast_log: bool = True, camera=None,
                 deck_half_size_m: float = 0.6, pinhole_image_every: int = 5,
                 trail_s: float = 10.0):
        kind, arg = parse_target(target) if isinstance(target, str) else target
        if int(image_every) < 1:
            raise ValueError(f"image_every must be >= 1, got {image_every!r}")
        if jpeg_quality is not None and not 1 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100 or None, got {jpeg_quality!r}")
        self.kind, self.target = kind, arg
        self.image_every = int(image_every)
        self.jpeg_quality = None if jpeg_quality is None else int(jpeg_quality)
        self.flow_arrow_scale = float(flow_arrow_scale)
        self.thrust_arrow_m_per_n = float(thrust_arrow_m_per_n)
        self._frames = 0
        self._last_phase: str | None = None
        self._closed = False
        if camera is None:
            from flightmath.camera import CameraParams
            camera = CameraParams()
        self.camera = camera
        self.deck_half_size_m = float(deck_half_size_m)
        self.pinhole_image_every = max(1, int(pinhole_image_every))
        self._trail: collections.deque = collections.deque(maxlen=max(2, int(25 * trail_s)))
        self._trail_updates = 0
        self._deck_offset = np.zeros(3)      # where the deck is in the 3-D view's frame
        self._have_truth = False
        self._ki = None                      # kI (N) per axis, for the integral plot
        self._client = None
        self._land = None                    # (t0, h0, w*) once LAND began
        self._last_mode = self._last_reason = None
        self._last_armed = None
        self.rec = rr.RecordingStream(application_id,
                                      recording_id=recording_id or str(uuid.uuid4()))
        self.rec.set_log_time_enabled(False)
        self.rec.set_log_tick_enabled(False)
        self._open_sink(kind, arg, tuning_blueprint() if blueprint else None)
        self._send = _Sender(self.rec, fast=fast_log)
        self._log_static(arm_length_m, rotor_radius_m)

    def _open_sink(self, kind: str, arg, blueprint) -> None:
        if kind == "save":
            self.rec.save(arg, default_blueprint=blueprint)
        elif kind == "connect":
            self.rec.connect_grpc(arg, default_blueprint=blueprint)
        elif kind == "spawn":
            self.rec.spawn(default_blueprint=blueprint)
        else:
            raise ValueError(f"{_USAGE}, got kind {kind!r}")

    def _log_static(self, arm_length_m: float, rotor_radius_m: float) -> None:
        """World axes and the vehicle model, once: static data costs nothing per frame."""
        log = self.rec.log
        log("world", rr.ViewCoordinates.FRD, static=True)
        arms, rings, colours = vehicle_model(arm_length_m, rotor_radius_m)
        log("world/vehicle/model/arms", rr.LineStrips3D(arms, colors=colours, radii=0.012),
            static=True)
        log("world/vehicle/model/rotors", rr.LineStrips3D(rings, colors=colours, radii=0.006),
            static=True)
        log("world/vehicle/model/body",
            rr.Boxes3D(half_sizes=[[0.06, 0.06, 0.03]], colors=[_ARM_RGB]), static=True)
        # Styles never change: static, so each tick sends only positions and vectors.
        log("camera/image/points", rr.Points2D.from_fields(colors=[_EST_RGB], radii=3.0),
            static=True)
        log("camera/image/flow", rr.Arrows2D.from_fields(colors=[_THRUST_RGB], radii=1.5),
            static=True)
        for path, (name, rgb) in SERIES.items():
            log(path, rr.SeriesLines(names=name, colors=None if rgb is None else [rgb]),
                static=True)
        for path in ("control/saturation/tilt", "control/saturation/thrust", "flow/valid",
                     "vehicle/armed", "mission/phase_index"):
            log(path, rr.SeriesLines(interpolation_mode="StepAfter"), static=True)
        cam = self.camera
        log("world/vehicle/camera", rr.Transform3D(mat3x3=cam.r_body_from_camera), static=True)
        log("world/vehicle/camera", rr.Pinhole(
            focal_length=[cam.fx_px, cam.fy_px], principal_point=[cam.cx_px, cam.cy_px],
            width=cam.width_px, height=cam.height_px, image_plane_distance=0.25), static=True)
        h = self.deck_half_size_m
        log("world/deck", rr.Boxes3D(centers=[[0.0, 0.0, 0.03]], half_sizes=[[h, h, 0.03]],
                                     colors=[(90, 110, 160)], fill_mode="solid"), static=True)
        log("world/trail", rr.LineStrips3D.from_fields(colors=[_TRUE_RGB], radii=0.008),
            static=True)
        log("world/vehicle/thrust", rr.Arrows3D.from_fields(colors=[_THRUST_RGB], radii=0.01),
            static=True)
        for name, rgb in (("est", _EST_RGB), ("true", _TRUE_RGB)):
            log(f"world/position/{name}", rr.Points3D.from_fields(colors=[rgb], radii=0.03),
                static=True)

    # -- plumbing -----------------------------------------------------------------------------
    def _at(self, t_vehicle_s: float) -> None:
        self.rec.set_time(TIMELINE, duration=float(t_vehicle_s))

    def _scalar(self, path: str, value) -> None:
        """One plotted value; None and NaN are skipped (a gap, not a spike to zero)."""
        if value is None:
            return
        v = float(value)
        if math.isfinite(v):
            self._send.scalar(path, v)

    def _xyz(self, prefix: str, v) -> None:
        if v is None:
            return
        v = np.asarray(v, dtype=float).reshape(3)
        for axis, value in zip("xyz", v):
            self._scalar(f"{prefix}/{axis}", value)

    def _euler_deg(self, prefix: str, q) -> None:
        roll, pitch, yaw = np.degrees(quat.to_euler(q))
        self._scalar(f"{prefix}/roll_deg", roll)
        self._scalar(f"{prefix}/pitch_deg", pitch)
        self._scalar(f"{prefix}/yaw_deg", yaw)

    def _image(self, image: np.ndarray):
        img = np.ascontiguousarray(image)
        if self.jpeg_quality is None:
            return rr.Image(img, color_model="L" if img.ndim == 2 else "BGR")
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise ValueError(f"cannot JPEG-encode an image of shape {img.shape}")
        return rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg")

    # -- what the flight logs -----------------------------------------------------------------
    def frame(self, t_vehicle_s: float, image_u8_gray, points_px=None,
              next_points_px=None) -> None:
        """The camera frame (every ``image_every``-th), the tracked points and their flow
        vectors (``FlowEstimate.points_px``/``next_points_px``) scaled ``flow_arrow_scale``."""
        self._at(t_vehicle_s)
        if image_u8_gray is not None and self._frames % self.image_every == 0:
            image = self._image(image_u8_gray)
            self.rec.log("camera/image", image)
            if (self._frames // self.image_every) % self.pinhole_image_every == 0:
                self.rec.log("world/vehicle/camera/image", image)
        if image_u8_gray is not None:
            self._frames += 1
        if points_px is None:
            return
        p0 = np.asarray(points_px, dtype=np.float32).reshape(-1, 2)
        self._send.send("camera/image/points", {"Points2D:positions": p0},
                        lambda: rr.Points2D(p0))
        if next_points_px is not None:
            p1 = np.asarray(next_points_px, dtype=np.float32).reshape(-1, 2)
            vectors = (p1 - p0) * np.float32(self.flow_arrow_scale)
            self._send.send("camera/image/flow",
                            {"Arrows2D:origins": p0, "Arrows2D:vectors": vectors},
                            lambda: rr.Arrows2D(origins=p0, vectors=vectors))

    def flow(self, t_vehicle_s: float, w_ned, valid: bool, n_inliers=None,
             residual_px=None) -> None:
        """The flow estimate ``w`` (only plotted when valid) and its quality."""
        self._at(t_vehicle_s)
        if valid and w_ned is not None:
            self._xyz("flow/w", w_ned)
        self._scalar("flow/valid", 1.0 if valid else 0.0)
        self._scalar("flow/inliers", n_inliers)
        self._scalar("flow/residual_px", residual_px)

    def setpoint(self, t_vehicle_s: float, u_ned, q_d, thrust_n: float) -> None:
        """The flow law's thrust vector, the attitude/thrust setpoint sent, and the thrust
        force as an arrow on the vehicle in the 3-D view."""
        self._at(t_vehicle_s)
        self._xyz("control/u", u_ned)
        self._scalar("control/thrust_n", thrust_n)
        q = unit_or_none(q_d, tolerance=None)
        if q is None:
            return
        self._euler_deg("control/setpoint", q)
        if thrust_n is not None and math.isfinite(float(thrust_n)):
            arrow = (-float(thrust_n) * self.thrust_arrow_m_per_n) * quat.to_matrix(q)[:, 2]
            self._send.send("world/vehicle/thrust", {"Arrows3D:vectors": arrow},
                            lambda: rr.Arrows3D(vectors=[arrow]))

    def attitude(self, t_vehicle_s: float, q_body_to_ned, position_ned=None) -> None:
        """The vehicle model's pose; ``q_body_to_ned`` is scalar-first and Rerun wants xyzw."""
        q = unit_or_none(q_body_to_ned, tolerance=None)
        if q is None:
            return
        self._at(t_vehicle_s)
        pose = {"Transform3D:quaternion": xyzw(q)}
        if position_ned is not None:
            pose["Transform3D:translation"] = np.asarray(position_ned, dtype=float).reshape(3)
        self._send.send("world/vehicle", pose, lambda: rr.Transform3D(
            translation=pose.get("Transform3D:translation"),
            quaternion=rr.Quaternion(xyzw=pose["Transform3D:quaternion"])))
        # The thrust arrow is drawn in NED axes at the vehicle: undo the attitude for it.
        inverse = xyzw(quat.conj(q))
        self._send.send("world/vehicle/thrust", {"Transform3D:quaternion": inverse},
                        lambda: rr.Transform3D(quaternion=rr.Quaternion(xyzw=inverse)))
        self._euler_deg("attitude", q)

    def heights(self, t_vehicle_s: float, sonar_m=None, flow_m=None, true_m=None) -> None:
        self._at(t_vehicle_s)
        self._scalar("height/sonar", sonar_m)
        self._scalar("height/flow", flow_m)
        self._scalar("height/true", true_m)

    def positions(self, t_vehicle_s: float, est_ned=None, true_ned=None) -> None:
        """Estimated and (SITL) true position as plots and as points in the 3-D view."""
        self._at(t_vehicle_s)
        for name, p in (("est", est_ned), ("true", true_ned)):
            if p is None:
                continue
            p = np.asarray(p, dtype=float).reshape(3)
            self._xyz(f"position/{name}", p)
            if np.all(np.isfinite(p)):
                q = p + self._deck_offset
                self._send.send(f"world/position/{name}", {"Points3D:positions": q},
                                lambda q=q: rr.Points3D([q]))
                if name == "est" and not self._have_truth:
                    self._place_vehicle(q)

    def _place_vehicle(self, p_ned) -> None:
        """The vehicle model at ``p_ned`` (the 3-D view's frame) and its trail."""
        p = np.asarray(p_ned, dtype=float).reshape(3)
        self._send.send("world/vehicle", {"Transform3D:translation": p},
                        lambda: rr.Transform3D.from_fields(translation=p))
        self._trail.append(p)
        self._trail_updates += 1
        if self._trail_updates % 5 == 0 and len(self._trail) > 1:
            self.rec.log("world/trail", rr.LineStrips3D.from_fields(strips=[np.array(self._trail)]))

    def truth(self, t_vehicle_s: float, pos_ned, deck_centre_ne=None, deck_height_m=None,
              euler_rad=None) -> None:
        """SITL: the true position (inertial NED) moves the model, the deck box is where the
        deck is (its top at height ``deck_height_m``), the true attitude is plotted."""
        self._at(t_vehicle_s)
        self._have_truth = True
        if deck_centre_ne is not None and deck_height_m is not None:
            self._deck_offset = np.array([deck_centre_ne[0], deck_centre_ne[1],
                                          -float(deck_height_m)])
            d = self._deck_offset
            self._send.send("world/deck", {"Transform3D:translation": d},
                            lambda: rr.Transform3D.from_fields(translation=d))
        if pos_ned is not None:
            self._place_vehicle(pos_ned)
        if euler_rad is not None:
            for name, v in zip(("roll", "pitch", "yaw"), euler_rad):
                self._scalar(f"attitude/true/{name}_deg", math.degrees(v))

    def motors(self, t_vehicle_s: float, pwm_us) -> None:
        self._at(t_vehicle_s)
        for i, v in enumerate(np.asarray(pwm_us, dtype=float).reshape(4), start=1):
            self._scalar(f"motors/{i}", v)

    def link(self, t_vehicle_s: float, report) -> None:
        """Any object with LinkReport's attribute names (duck-typed: no link import here)."""
        self._at(t_vehicle_s)
        self._scalar("link/loss", report.loss_fraction)
        self._scalar("link/rx_Bps", report.rx_bytes_per_s)
        self._scalar("link/tx_Bps", report.tx_bytes_per_s)
        rtt = report.rtt_last_s
        # exactly 0 only in lockstep, where the clock stands still while a packet crosses
        self._scalar("link/rtt_ms", None if rtt is None or rtt == 0.0 else 1e3 * rtt)
        self._scalar("link/bad_data", report.bad_data)

    def phase(self, t_vehicle_s: float, name) -> None:
        """The mission phase, logged on change only, so the flight loop may call it every tick
        and the text log still lists transitions."""
        name = name.value if isinstance(name, Phase) else str(name)
        if name == self._last_phase:
            return
        self._last_phase = name
        self._at(t_vehicle_s)
        self.rec.log("mission/phase", rr.TextLog(name, level="INFO"))
        self._scalar("mission/phase_index", PHASE_INDEX.get(name, -1))

    # -- the tuning panels: one step's row (groundstation.record.COLUMNS) ----------------------
    def attach(self, loop) -> None:
        """Feed the tuning panels from the flight loop's step rows and the client's status
        texts (``groundstation.record.step_rows``: the same rows a recording keeps)."""
        from ..record import step_rows
        self.configure(gains=loop.gains)
        self._client = loop.client
        step_rows(loop).sinks.append(self.take)
        loop.client.add_listener(self._on_message)

    def configure(self, gains=None) -> None:
        if gains is not None:
            self._ki = np.asarray(gains.ki_n, dtype=float)

    def _on_message(self, msg, t_host_s) -> None:
        """Reader thread: STATUSTEXT to ``vehicle/status`` at its vehicle time."""
        if msg.get_type() != "STATUSTEXT" or self._client is None:
            return
        c = self._client
        if not c.timesync_synced:
            return
        text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii", "replace")
        self.status_text(c.host_to_vehicle_s(t_host_s), msg.severity, text)

    def status_text(self, t_vehicle_s: float, severity: int, text: str) -> None:
        self._at(t_vehicle_s)
        self.rec.log("vehicle/status", rr.TextLog(str(text),
                                                  level=_SEVERITY_LEVEL.get(int(severity), "INFO")))

    def _row_time(self, r: dict):
        for key in ("est_t_s", "t_frame_s", "frame_t_vehicle_s"):
            if r.get(key) is not None:
                return r[key]
        c = self._client
        if c is not None and r.get("t_host_s") is not None and c.timesync_synced:
            return c.host_to_vehicle_s(r["t_host_s"])
        return None

    def take(self, r: dict, frame=None) -> None:
        """One step's row: w*, the ideal descent, integral terms, saturation, the gain
        schedule, flow quality, latency, the firmware's mode and armed state."""
        t = self._row_time(r)
        if t is None:
            return
        self._at(t)
        sc = self._scalar
        if r.get("w_star_1_s") is not None:
            sc("flow/w_star", r["w_star_1_s"])
        phase = r.get("phase")
        if phase == Phase.LAND.value:
            if self._land is None and r.get("w_star_1_s") is not None:
                h0 = r.get("sonar_h_m") if r.get("sonar_h_m") is not None else r.get("sonar_m")
                if h0 is not None:
                    self._land = (t, float(h0), float(r["w_star_1_s"]))
            if self._land is not None:
                t0, h0, ws = self._land
                sc("height/ideal", h0 * math.exp(-ws * (t - t0)))
        if r.get("est_t_s") is not None:
            sc("flow/tracked", r.get("n_tracked"))
            sc("flow/condition", r.get("condition"))
            reason = r.get("reason") or ""
            key = reason.split(" (")[0]
            if reason and key != self._last_reason:
                self.rec.log("flow/reason", rr.TextLog(reason, level="WARN"))
            self._last_reason = key if reason else None
        if r.get("int_x") is not None and self._ki is not None:
            for k, axis in enumerate("xyz"):
                sc(f"control/integral/{axis}", self._ki[k] * float(r[f"int_{axis}"]))
        for name in ("tilt", "thrust"):
            v = r.get(f"{name}_clamped")
            if v is not None:
                sc(f"control/saturation/{name}", 1.0 if v else 0.0)
        sc("control/thrust_frac", r.get("thrust_frac"))
        sc("gains/height_scale", r.get("height_scale"))
        sc("gains/k_h", r.get("k_h_1_s"))
        if r.get("latency_s") is not None:
            sc("latency/frame_ms", 1e3 * float(r["latency_s"]))
        mode = r.get("mode")
        if mode and mode != self._last_mode:
            self._last_mode = mode
            self.rec.log("vehicle/mode", rr.TextLog(f"mode {mode}", level="INFO"))
        armed = r.get("armed")
        if armed is not None and armed != self._last_armed:
            self._last_armed = armed
            self.rec.log("vehicle/mode", rr.TextLog("armed" if armed else "disarmed",
                                                    level="WARN" if armed else "INFO"))
        if armed is not None:
            sc("vehicle/armed", 1.0 if armed else 0.0)

    # -- lifetime -----------------------------------------------------------------------------
    def close(self, timeout_s: float = 10.0) -> bool:
        """Flush and let go of the sink; a ``save:`` file is complete (footer written) after.

        Returns False, with a warning logged, if not everything could be delivered in
        ``timeout_s`` (a viewer that went away): ending a flight must not fail on telemetry."""
        if self._closed:
            return True
        self._closed = True
        if self._client is not None:
            try:
                self._client.remove_listener(self._on_message)
            except Exception:  # noqa: BLE001 - the client may be gone already
                pass
        ok = True
        try:
            self.rec.flush(timeout_sec=timeout_s)
        except Exception as exc:  # noqa: BLE001 - Rerun raises RuntimeError for sink errors
            ok = False
            _log.warning("rerun: telemetry not fully delivered to %s %s: %s",
                         self.kind, self.target or "", exc)
        self.rec.disconnect()
        return ok

    def __enter__(self) -> "RerunTelemetry":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
