"""``groundstation run``: fly the mission on hardware.

The same :class:`~groundstation.flight.FlightLoop` as ``groundstation sitl``,
over whatever link and video the operator names: a serial port (the XBee
or 3DR radio; or ``tcp:``/``udp:`` strings, see
:mod:`groundstation.link.transport`) and any source
:func:`~groundstation.video.sources.open_source` accepts (USB capture device,
video file, image folder, ``sitl:HOST:PORT``).  Nothing here knows whether
the vehicle is real: pointed at ``firmware-sim``'s pseudo-terminal and video
port it flies the emulator exactly as it would the APM.

Order of work, so bad input costs nothing: every check that needs no
vehicle (``--rerun`` spec, config files, signing key, video path, tlog
folder, connection string) runs before the port is opened; then the
heartbeat (``--timeout``), the video, the Rerun sink and the flight.  A
flight that never started leaves no tlog behind (or the old one as it was).

The operator (:mod:`groundstation.operator`) can hold, land, abort or
disarm at any time from stdin; Ctrl-C is abort (the vehicle's LAND mode),
and the program ends once the vehicle is down, or at a second Ctrl-C.
When the program ends with the vehicle still armed (second Ctrl-C,
``--max-time``, an error), it puts the vehicle in LAND mode on the way out:
a vehicle left in GUIDED_NOGPS would hold its last setpoint with nobody
flying it.

Exit status: 0 when the mission did what it was for (land: DONE after
TOUCHDOWN; hover: reached HOVER and flew until the operator or
``--max-time`` stopped it), 1 when it did not (ABORT, stopped early),
2 on an error (bad input, no vehicle, no video, a failure in flight).
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import re
import signal
import sys
import threading
import time
from pathlib import Path

from flightmath.camera import CameraParams
from flightmath.params import load
from flightmath.vehicle import Vehicle

from .config import load_groundstation_config
from .control.flow_control import FlowGains
from .mission import MissionParams, Operator, Phase

PROG = "groundstation run"
_SITL_SPEC = re.compile(r"^sitl:[^:]+:\d+$")
_USB_INDEX = re.compile(r"^(usb:)?\d+$")


class RunError(Exception):
    """A problem the operator can fix (bad input, nothing on the port): exit 2, message only."""


@dataclasses.dataclass
class Setup:
    """Everything checked and loaded before the port is opened."""
    mission: MissionParams
    gains: FlowGains
    camera: CameraParams
    vehicle: Vehicle
    key: bytes | None
    rerun: str | None


@dataclasses.dataclass
class Flight:
    """What happened, for the exit status and the summary."""
    phases: list = dataclasses.field(default_factory=list)   # (vehicle time s, phase name)
    stop: str | None = None        # "quit", "ctrl-c", "max-time", "video ended", "ctrl-c twice"
    stop_index: int | None = None  # len(phases) when the stop was asked
    error: str | None = None
    started_s: float = dataclasses.field(default_factory=time.monotonic)

    def request_stop(self, why: str) -> None:
        if self.stop is None:
            self.stop, self.stop_index = why, len(self.phases)


# -- before the link ------------------------------------------------------------------------
def prepare(args) -> Setup:
    """All the checks that need no vehicle; RunError / ValueError name what is wrong."""
    rerun = None
    if args.rerun:
        from .telemetry import parse_target
        parse_target(args.rerun)              # a typo fails now, not after the take-off
        rerun = args.rerun
    mission, gains = load_groundstation_config(args.config)
    if args.mission:
        mission = dataclasses.replace(mission, mission=args.mission)
    camera = load(args.camera, CameraParams)
    vehicle = load(args.vehicle, Vehicle)
    from flightmath.mavlink_codec import read_key_file
    key = read_key_file(args.key) if args.key else None
    check_video_spec(args.video)
    _check_numbers(args)
    if args.tlog and not Path(args.tlog).parent.is_dir():
        raise RunError(f"--tlog {args.tlog}: folder {Path(args.tlog).parent} does not exist")
    if getattr(args, "record", None):
        from .record import check_folder
        if args.tlog:
            raise RunError(f"--tlog and --record: the recording keeps the tlog itself "
                           f"({Path(args.record) / 'flight.tlog'}); give one of them")
        check_folder(args.record)
    if getattr(args, "forward", None):
        from .forward import parse_forward
        parse_forward(args.forward)
    from .link.transport import parse_connection_string
    parse_connection_string(args.connect)
    return Setup(mission, gains, camera, vehicle, key, rerun)


def check_video_spec(spec: str) -> None:
    """A path that is not there fails here, before the vehicle is even asked.

    A capture index (``0``, ``usb:0``) or a SITL stream can only be tried
    by opening it, which waits for the heartbeat (the order ``sitl`` uses)."""
    s = str(spec).strip()
    if s.startswith("sitl:"):
        if not _SITL_SPEC.match(s):
            raise RunError(f"--video {spec!r}: expected sitl:HOST:PORT")
        return
    if _USB_INDEX.match(s):
        return
    path = Path(s.removeprefix("usb:"))
    if not path.exists():
        raise RunError(f"--video {spec}: no such video file, image folder or capture device")


def _check_numbers(args) -> None:
    if not args.timeout > 0:
        raise RunError(f"--timeout must be > 0 s, got {args.timeout:g}")
    if args.max_time is not None and not args.max_time > 0:
        raise RunError(f"--max-time must be > 0 s, got {args.max_time:g}")
    if not 0 <= args.capture_latency_ms < 10_000:
        raise RunError(f"--capture-latency-ms must be in 0..10000, got {args.capture_latency_ms:g}")


# -- the link and the video -----------------------------------------------------------------
class _TlogGuard:
    """Puts a tlog back as it was (absent, or its old length) if the flight never started:
    a file of heartbeats from a failed start is not a flight record."""

    def __init__(self, path: str | None):
        self.path = Path(path) if path else None
        self.size = self.path.stat().st_size if self.path and self.path.exists() else None

    def undo(self) -> None:
        if self.path is None or not self.path.exists():
            return
        if self.size is None:
            self.path.unlink()
        else:
            with open(self.path, "r+b") as f:
                f.truncate(self.size)


def connect(args, setup: Setup, tlog_path=None):
    from .link.client import VehicleClient
    try:
        return VehicleClient(args.connect, key=setup.key, tlog_path=tlog_path or args.tlog)
    except (OSError, ValueError) as exc:
        raise RunError(f"cannot open {args.connect}: {exc}") from None


def wait_vehicle(client, args) -> None:
    try:
        state = client.wait_heartbeat(timeout_s=args.timeout)
    except TimeoutError:
        hint = "vehicle powered? radio paired? baud rate?"
        if args.key:
            hint += f" the vehicle's signing key the same as {args.key}?"
        raise RunError(f"no heartbeat on {args.connect} within {args.timeout:g} s "
                       f"({hint})") from None
    _say(f"vehicle on {args.connect}: type {state.mav_type}, mode {state.mode_name}, "
         f"{'armed' if state.armed else 'disarmed'}")
    if state.armed:
        _say("warning: the vehicle is already armed")


class _RealTime:
    """A recording (file, folder) replayed at its own rate from now, on the host clock.

    Unpaced, a file is read as fast as it decodes, stamped from 0 s: times the
    telemetry never had, and a loop that floods the radio."""

    def __init__(self, source):
        self._source = source

    def read(self, timeout_s=None):
        frame = self._source.read(timeout_s)
        if frame is not None:
            wait = frame.t_host_s - time.monotonic()
            if wait > 0:
                time.sleep(wait)
        return frame

    def __getattr__(self, name):
        return getattr(self._source, name)


def open_video(args, camera):
    from .video.sources import FolderSource, VideoFileSource, open_source
    try:
        source = open_source(args.video, camera, capture_latency_s=args.capture_latency_ms * 1e-3,
                             start_s=time.monotonic())
    except (OSError, ValueError) as exc:
        raise RunError(f"cannot open video source {args.video}: {exc}") from None
    if isinstance(source, (FolderSource, VideoFileSource)):
        return _RealTime(source)
    return source


# -- Ctrl-C ---------------------------------------------------------------------------------
class Interrupts:
    """Ctrl-C counted, not raised: a KeyboardInterrupt in the middle of a loop
    step could leave a command half sent.  The flight loop acts on the count
    between steps.  Outside the main thread (no signals there) it does nothing."""

    def __init__(self):
        self.count = 0
        self._old = None

    def __enter__(self) -> "Interrupts":
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._on_sigint)
        return self

    def __exit__(self, *exc) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)

    def _on_sigint(self, signum, frame) -> None:
        self.count += 1


# -- the flight -----------------------------------------------------------------------------
def fly(loop, client, keys, interrupts: Interrupts, max_time_s: float | None,
        flight: Flight) -> None:
    """Step the loop until the mission is over or the operator or the clock stops it;
    what happened goes into ``flight`` as it happens (an exception keeps it)."""
    seen_interrupts = 0
    while True:
        if interrupts.count > seen_interrupts:
            seen_interrupts = interrupts.count
            if seen_interrupts >= 2:
                flight.request_stop("ctrl-c")
                flight.stop = "ctrl-c twice"      # the stop still dates from the first
                _say("Ctrl-C again: exit now")
                break
            flight.request_stop("ctrl-c")
            loop.request(Operator.ABORT)
            _say("Ctrl-C: abort (the vehicle's LAND mode); the program ends once it is down, "
                 "Ctrl-C again to exit now")
        if max_time_s is not None and time.monotonic() - flight.started_s >= max_time_s:
            flight.request_stop("max-time")
            _say(f"--max-time {max_time_s:g} s reached")
            break
        more = loop.step()
        if keys.quit.is_set():
            flight.request_stop("quit")
        if getattr(loop.source, "exhausted", False):
            _video_ended(loop, flight)
        _note_phase(loop, client, flight)
        if not more:
            break


def _video_ended(loop, flight: Flight) -> None:
    """No more frames (end of a file): abort, and pace the loop, which no read paces now."""
    if flight.stop is None:
        _say("the video source has ended: abort")
        loop.request(Operator.ABORT)
        flight.request_stop("video ended")
    time.sleep(1.0 / 25.0)


def _note_phase(loop, client, flight: Flight) -> None:
    name = loop.state.phase.value
    if flight.phases and flight.phases[-1][1] == name:
        return
    t_v = client.host_to_vehicle_s(client.now_s()) if client.timesync_synced else 0.0
    flight.phases.append((t_v, name))
    log = loop.state.log
    why = log[-1].split(": ", 1)[-1] if log else ""
    _say(f"phase {name} (vehicle {t_v:.2f} s){': ' + why if why else ''}")


def make_safe(client, flight: Flight) -> None:
    """Leave no vehicle armed without a reason: DONE means disarmed (the
    operator's disarm went out once, unacknowledged); stopped early, the
    vehicle's own LAND mode brings it down."""
    st = client.vehicle_state
    if st is None or not st.armed:
        return
    done = bool(flight.phases) and flight.phases[-1][1] == Phase.DONE.value
    try:
        if done:
            client.disarm(force=True, timeout_s=0.5, retries=3)
            _say("disarmed")
        else:
            client.set_mode("LAND", timeout_s=0.5, retries=3)
            _say("the vehicle is still armed: switched to LAND mode (it lands and disarms itself)")
    except (TimeoutError, OSError) as exc:
        _say(f"warning: could not make the vehicle safe: {exc}")


def exit_code(mission: str, flight: Flight) -> int:
    if flight.error is not None:
        return 2
    names = [p for _, p in flight.phases]
    if names[-2:] == [Phase.TOUCHDOWN.value, Phase.DONE.value]:
        return 0                    # landed (a hover mission the operator landed too)
    if mission == "hover" and flight.stop in ("quit", "ctrl-c", "ctrl-c twice", "max-time"):
        before = names[:flight.stop_index]
        if Phase.HOVER.value in before and Phase.ABORT.value not in before:
            return 0                # hovered until told to stop
    return 1


# -- the summary ----------------------------------------------------------------------------
def summary(loop, client, source, flight: Flight, mission: str, code: int) -> dict:
    frames = loop.log.frames if loop is not None else 0          # counted over the whole flight
    valid = loop.log.flow_valid_frames if loop is not None else 0
    out = {
        "exit_code": code,
        "mission": mission,
        "stopped_by": flight.stop,
        "error": flight.error,
        "wall_time_s": round(time.monotonic() - flight.started_s, 2),
        "phases": [f"{t:.2f} {p}" for t, p in flight.phases],
        "mission_log": list(loop.state.log) if loop is not None else [],
        "frames": frames,
        "flow_valid_frames": valid,
        "flow_valid_fraction": round(valid / frames, 4) if frames else None,
        "video": dict(getattr(source, "counters", {}) or {}),
        "link": _link_summary(client),
    }
    return _json_safe(out)


def _link_summary(client) -> dict:
    r = client.link_report()
    out = {k: v for k, v in dataclasses.asdict(r).items() if k != "streams"}
    out["summary"] = r.summary()
    return out


def _json_safe(value):
    """NaN and infinity are not JSON: None instead."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def _print_summary(out: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(out), flush=True)
        return
    for k, v in out.items():
        if k != "mission_log":
            print(f"{k}: {v}")
    for line in out["mission_log"]:
        print(f"  {line}")
    sys.stdout.flush()


def _say(text: str) -> None:
    print(f"{PROG}: {text}", file=sys.stderr, flush=True)


# -- main -----------------------------------------------------------------------------------
def main(args) -> int:
    try:
        setup = prepare(args)
    except (RunError, ValueError, OSError) as exc:
        _say(str(exc))
        return 2
    tlog = _TlogGuard(args.tlog)
    started = False
    try:
        with contextlib.ExitStack() as stack:
            recorder = None
            if getattr(args, "record", None):
                from .record import FlightRecorder
                recorder = FlightRecorder(args.record)
                stack.callback(recorder.close)      # after the client: its tlog closed first
            client = connect(args, setup, recorder.tlog_path if recorder is not None else None)
            stack.callback(client.close)
            if getattr(args, "forward", None):
                from .forward import Forwarder
                stack.callback(Forwarder(args.forward, client).close)
            wait_vehicle(client, args)
            source = open_video(args, setup.camera)
            stack.callback(source.close)
            telemetry = None
            if setup.rerun:
                from .telemetry import RerunTelemetry
                telemetry = RerunTelemetry(setup.rerun,
                                           arm_length_m=setup.vehicle.airframe.arm_length_m,
                                           camera=setup.camera)
                stack.callback(telemetry.close)
            loop = _flight_loop(client, source, setup, telemetry)
            if recorder is not None:
                recorder.attach(loop, source=str(args.video), connect=str(args.connect))
            started = True
            return _run(args, setup, loop, client, source)
    except (RunError, ValueError, OSError) as exc:
        _say(str(exc))
        return 2
    except KeyboardInterrupt:
        _say("interrupted before the flight")
        return 1
    finally:
        if not started:
            tlog.undo()


def _flight_loop(client, source, setup: Setup, telemetry=None):
    from .flight import FlightLoop
    from .flow.pipeline import FlowPipeline
    return FlightLoop(client, source, FlowPipeline(setup.camera), setup.vehicle, setup.gains,
                      setup.mission, telemetry=telemetry)


def _run(args, setup: Setup, loop, client, source) -> int:
    """The flight itself, with the operator's keyboard and Ctrl-C live; always a summary."""
    from .operator import KeyboardOperator
    _say(f"mission {setup.mission.mission}: take-off to {setup.mission.takeoff_height_m:g} m"
         + (f", hover {setup.mission.hover_s:g} s, land" if setup.mission.mission == "land"
            else ", hover until told"))
    flight = Flight()
    with Interrupts() as interrupts, KeyboardOperator(loop) as keys:
        try:
            fly(loop, client, keys, interrupts, args.max_time, flight)
        except Exception as exc:          # in flight: report, make safe, never a traceback only
            flight.error = f"{type(exc).__name__}: {exc}"
            _say(f"error in flight: {flight.error}")
        make_safe(client, flight)
    code = exit_code(setup.mission.mission, flight)
    _print_summary(summary(loop, client, source, flight, setup.mission.mission, code), args.json)
    return code
