"""``groundstation sitl``: fly the mission against ``firmware-sim`` in its own process.

The emulator is started as a subprocess; the ground station reaches it only
as it would reach hardware: the MAVLink link over the emulated XBee pair's
pseudo-terminal and the video over the SITL video socket.  The emulator's
ground-truth side channel (UDP) is read for the summary only; no controller
sees it.

Scenarios are folders in ``configs/scenarios/``: ``world.toml`` (what the
emulator flies in), ``mission.toml`` (:class:`groundstation.mission.MissionParams`) and,
optionally, ``scene.toml`` (what the camera sees: floor and deck textures, camera effects;
passed to the emulator as ``--scene``, which ``groundstation sitl --scene FILE`` overrides).
"""
from __future__ import annotations

import json
import math
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

import flowland_configs
from flightmath._jit import compiled_signatures
from flightmath.camera import CameraParams
from flightmath.mavlink_codec import make_codec
from flightmath.params import load
from flightmath.vehicle import Vehicle

from .control.flow_control import FlowGains
from .flight import FlightLoop
from .flow.pipeline import FlowPipeline
from .link.client import VehicleClient
from .link.lockstep import LockstepPeer, SteppedClock
from .mission import MissionParams, Phase
from .video.sources import open_source
from .warmup import warm_up

CONFIGS = flowland_configs.DIR


TRUTH_NAMES = ("TRUTH_POS", "TRUTH_VEL", "TRUTH_DECK", "TRUTH_DCEN", "ATT")   # a complete row
TRUTH_PENDING_KEPT = 64     # rows still being filled (their datagram cut short) kept at most


class TruthRecorder:
    """The emulator's ground truth, keyed by sim time (s).

    A flight of any length: each complete row streams at once to an anonymous
    temporary file (16 float64: time_usec and the five 3-vectors of
    ``TRUTH_NAMES``), so memory holds only the rows still being filled (at
    most ``TRUTH_PENDING_KEPT``) and the newest complete one; :meth:`table`
    reads the file back (sorted by time, the last copy of a time kept)."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # Lockstep runs many times faster than real time: room for bursts.
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self._codec = make_codec(255, 199)
        self.rows: dict[int, dict] = {}     # time_usec -> the row being filled
        self._att = None
        self._latest: tuple[int, dict] | None = None    # the newest complete row
        self._file = tempfile.TemporaryFile()
        self._file_lock = threading.Lock()
        self.complete_rows = 0
        self._stop = False
        self.datagrams = 0                  # one per TruthPublisher.publish
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop:
            try:
                data = self.sock.recv(8192)
            except OSError:
                continue
            self.datagrams += 1
            for m in self._codec.parse_buffer(data) or []:
                kind = m.get_type()
                if kind == "SIM_STATE":      # sent just before its instant's DEBUG_VECTs
                    self._att = (m.roll, m.pitch, m.yaw)
                elif kind == "DEBUG_VECT":
                    row = self.rows.setdefault(m.time_usec, {})
                    row[m.name] = (m.x, m.y, m.z)
                    if "ATT" not in row and self._att is not None:
                        row["ATT"] = self._att
                    if len(row) >= 5:
                        self._complete(m.time_usec, self.rows.pop(m.time_usec))
                    while len(self.rows) > TRUTH_PENDING_KEPT:
                        self.rows.pop(next(iter(self.rows)))     # the oldest, never completed

    def _complete(self, t_usec: int, row: dict) -> None:
        values = [float(t_usec)]
        for name in TRUTH_NAMES:
            values.extend(row.get(name, (math.nan,) * 3))
        with self._file_lock:
            self._file.write(np.array(values, dtype=np.float64).tobytes())
            self.complete_rows += 1
        self._latest = (t_usec, row)

    def wait_rows(self, sent: int, timeout_s: float) -> bool:
        """Wait until ``sent`` datagrams have arrived (the emulator's count)."""
        deadline = time.monotonic() + timeout_s
        while self.datagrams < sent and time.monotonic() < deadline:
            time.sleep(0.01)
        return self.datagrams >= sent

    def latest(self) -> dict | None:
        """The newest complete truth row (for live telemetry), or None."""
        latest = self._latest
        return None if latest is None else dict(latest[1], t=latest[0] * 1e-6)

    def table(self) -> dict[str, np.ndarray]:
        with self._file_lock:
            self._file.flush()
            self._file.seek(0)
            data = np.frombuffer(self._file.read(), dtype=np.float64).reshape(-1, 16)
            self._file.seek(0, 2)
        order = np.argsort(data[:, 0], kind="stable")
        data = data[order]
        if len(data):       # a time twice: the last copy, as a dict keyed by time would hold
            data = data[np.append(data[1:, 0] != data[:-1, 0], True)]
        t = np.array(data[:, 0], dtype=float) * 1e-6
        col = {name: np.ascontiguousarray(data[:, 1 + 3 * i:4 + 3 * i]) for i, name in enumerate(TRUTH_NAMES)}
        return {"t": t, "pos": col["TRUTH_POS"], "vel": col["TRUTH_VEL"], "deck": col["TRUTH_DECK"],
                "centre": col["TRUTH_DCEN"], "att": col["ATT"]}

    def close(self):
        """Stop receiving; :meth:`table` still reads what arrived (the file goes with the object)."""
        self._stop = True
        self._thread.join(1)
        self.sock.close()


def summarise(truth: dict, phases: list[tuple[float, str]], touched: bool, wall_s: float,
              deadline_misses: int | None, deck_half_size_m: float = math.inf) -> dict:
    """The flight from the truth.  ``on_deck``: where it ended, the gear down within the
    deck's square (a vehicle that drifted off the deck and set down on the floor beside it
    has touched down, and not landed); ``end_offset_m``: how far from the deck's centre."""
    t, pos, vel, deck, centre, att = (truth[k] for k in ("t", "pos", "vel", "deck", "centre", "att"))
    height = -pos[:, 2] - deck[:, 0]                     # CoM above the deck top
    gear = deck[:, 2]                                    # gear above the surface below
    hover = [(a, b) for (a, name), (b, _) in zip(phases, phases[1:] + [(t[-1] if len(t) else 0, "")])
             if name == "HOVER"]
    out = {"touched_down": bool(touched), "touchdown_rel_speed_m_s": None, "bounce_m": None,
           "descent_max_rise_m": None, "hover_drift_m": None, "height_rmse_m": None, "max_tilt_deg": None, "sim_time_s": round(float(t[-1]), 2) if len(t) else 0.0,
           "wall_time_s": round(wall_s, 2), "deadline_misses": deadline_misses}
    if hover:
        a, b = hover[0]
        sel = (t >= a) & (t <= b)
        if sel.sum() > 2:
            rel = pos[sel, :2] - centre[sel, :2]
            out["hover_drift_m"] = round(float(np.linalg.norm(rel[-1] - rel[0])), 4)
            h = height[sel]
            out["height_rmse_m"] = round(float(np.sqrt(np.mean((h - h[0]) ** 2))), 4)
    airborne = gear > 0.02
    if airborne.any():
        tilt = np.degrees(np.arccos(np.cos(att[airborne, 0]) * np.cos(att[airborne, 1])))
        out["max_tilt_deg"] = round(float(tilt.max()), 2)
    land = [a for a, name in phases if name == "LAND"]
    if land:
        out.update(_touchdown(t, vel, deck, height, gear, land[0]))
    out["on_deck"] = out["end_offset_m"] = None
    if len(t):
        off = np.abs(pos[-1, :2] - centre[-1, :2])
        out["end_offset_m"] = round(float(np.hypot(*off)), 4)
        out["on_deck"] = bool(gear[-1] <= 0.01 and off.max() <= deck_half_size_m)
    return out


def _touchdown(t, vel, deck, height, gear, t_land: float) -> dict:
    """The landing, from the truth: closing speed at the first contact after
    LAND began, how high it bounced after it, and how much the height above
    the deck ever rose during the descent (after its first second)."""
    out = {"touchdown_rel_speed_m_s": None, "bounce_m": None, "descent_max_rise_m": None}
    after = np.flatnonzero((t >= t_land) & (gear <= 0.002))   # a foot on the deck (sag ~1 mm)
    if not len(after) or after[0] == 0:
        return out
    k = after[0]
    closing = vel[: k + 1, 2] + deck[: k + 1, 1]             # NED down speed minus the deck's
    out["touchdown_rel_speed_m_s"] = round(float(closing[k - 1:k + 1].max()), 4)
    out["bounce_m"] = round(float(gear[k:].max()), 4)
    sel = (t >= t_land + 1.0) & (np.arange(len(t)) <= k)
    if sel.sum() > 1:
        h = height[sel]
        out["descent_max_rise_m"] = round(float(np.max(h - np.minimum.accumulate(h))), 4)
    return out


def _publish_truth(tel, row: dict | None) -> None:
    """SITL only: the true height above the deck and position relative to its centre."""
    if row is None:
        return
    pos, deck, centre = row["TRUTH_POS"], row["TRUTH_DECK"], row["TRUTH_DCEN"]
    if hasattr(tel, "truth"):                # the 3-D view: the vehicle and the deck where they are
        tel.truth(row["t"], pos, centre[:2], deck[0], row.get("ATT"))
    tel.heights(row["t"], true_m=-pos[2] - deck[0])
    tel.positions(row["t"], true_ned=(pos[0] - centre[0], pos[1] - centre[1], pos[2] + deck[0]))


def _deck_half_size_m(scenario: Path) -> float:
    """The deck's half size from the scenario's world.toml (the 3-D view; on the deck or not)."""
    import tomllib
    try:
        world = tomllib.loads((scenario / "world.toml").read_text())
        return float(world.get("platform", {}).get("half_size_m", 0.6))
    except (OSError, ValueError, TypeError):
        return 0.6


class Emulator:
    """``firmware-sim`` as a child process, and what it says on stdout.

    Its stdout is read by a thread from the start: ``name: value`` lines, the
    ports first, ``ready:`` once its kernels are compiled, ``summary: {json}``
    at exit.  stderr is kept (the last lines) for error messages.  The child
    is told to die with us (PR_SET_PDEATHSIG on Linux), so even a ground
    station killed with SIGKILL leaves no emulator and no radio folder behind.
    """

    def __init__(self, cmd: list[str], preexec=None):
        """``preexec``: also run in the child before exec (e.g. a test's resource limit)."""
        def before_exec():
            _die_with_parent()
            if preexec is not None:
                preexec()
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     preexec_fn=before_exec)
        self.lines: queue.Queue = queue.Queue()
        self.stdout_tail: deque = deque(maxlen=200)   # every line, as it came (the last 200)
        self.stderr_tail: deque = deque(maxlen=200)
        self.ports: dict[str, str] = {}               # what wait_ready found
        self.summary: dict | None = None
        self._threads = [threading.Thread(target=self._read_stdout, daemon=True),
                         threading.Thread(target=self._read_stderr, daemon=True)]
        for t in self._threads:
            t.start()

    def _read_stdout(self):
        for line in self.proc.stdout:
            self.stdout_tail.append(line.rstrip("\n"))
            name, _, value = line.partition(":")
            if name == "summary":
                try:
                    self.summary = json.loads(value)
                except json.JSONDecodeError:
                    self.stderr_tail.append(f"unreadable summary line: {line.strip()[:200]}")
            self.lines.put((name.strip(), value.strip()))
        self.lines.put(None)

    def _read_stderr(self):
        for line in self.proc.stderr:
            self.stderr_tail.append(line.rstrip())

    def wait_ready(self, timeout_s: float = 300.0, say=None) -> dict[str, str]:
        """The ports it announced, once it says ``ready``.  A first run compiles
        its kernels (~30 s on two cores): ``say`` hears what we wait for."""
        ports: dict[str, str] = {}
        start = time.monotonic()
        told = False
        while "ready" not in ports:
            left = timeout_s - (time.monotonic() - start)
            if left <= 0:
                raise RuntimeError(f"firmware-sim not ready after {timeout_s:g} s:\n" + self.tail())
            try:
                item = self.lines.get(timeout=min(left, 2.0))
            except queue.Empty:
                if say is not None and not told:
                    say("waiting for firmware-sim to be ready")
                    told = True
                continue
            if item is None:
                self.proc.wait(10)
                raise RuntimeError("firmware-sim exited before it was ready:\n" + self.tail())
            name, value = item
            if value:
                ports[name] = value.split()[0]
        self.ports = ports
        return ports

    def tail(self) -> str:
        time.sleep(0.05)     # let the stderr thread catch up with a process that just ended
        return "\n".join(self.stderr_tail)[-2000:]

    def stop(self, timeout_s: float = 10.0) -> dict | None:
        """SIGTERM, wait, and the summary it wrote (None if it wrote none)."""
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        for t in self._threads:
            t.join(2.0)
        return self.summary


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the ground station dies (Linux)."""
    try:
        import ctypes
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)          # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def run(scenario: Path, seed: int = 0, max_time_s: float = 120.0, verbose: bool = False,
        lockstep: bool = False, video_latency_ms: float = 40.0, compute_ms: float = 10.0,
        gains: FlowGains | None = None, rerun: str | None = None,
        extra_emulator_args: tuple[str, ...] = (), record: str | Path | None = None,
        forward: str | None = None) -> dict:
    """Fly the scenario's mission against ``firmware-sim`` in its own process.

    ``max_time_s`` bounds the flight: wall-clock seconds from when both
    processes are ready in real time, simulated seconds in lockstep.  ``record``: a folder
    for :class:`groundstation.record.FlightRecorder` (frames, tlog, table; the truth table
    at the end).  ``forward``: ``udp:HOST:PORT`` of another ground station
    (:mod:`groundstation.forward`).  KeyboardInterrupt (Ctrl-C,
    or SIGTERM as :func:`main` maps it) ends the flight early: the emulator is
    stopped and the summary says ``interrupted``.
    """
    mission = load(scenario / "mission.toml", MissionParams)
    vehicle = load(CONFIGS / "vehicle.toml", Vehicle)
    camera = load(CONFIGS / "camera.toml", CameraParams)
    say = (lambda m: print(f"groundstation: {m}", file=sys.stderr, flush=True)) if verbose else None
    truth = TruthRecorder()
    cmd = [sys.executable, "-m", "firmware_sim.cli", "--seed", str(seed), "--video", "0",
           "--video-latency-ms", str(video_latency_ms), "--truth-udp", str(truth.port),
           "--world", str(scenario / "world.toml"), *extra_emulator_args]
    # The scenario's own scene (textures, camera effects), unless the caller names one.
    if (scenario / "scene.toml").is_file() and "--scene" not in extra_emulator_args:
        cmd += ["--scene", str(scenario / "scene.toml")]
    if lockstep:
        cmd += ["--lockstep", "--compute-ms", str(compute_ms)]
    start = time.monotonic()
    emulator = Emulator(cmd)
    loop = None
    ready_s = flown_s = None
    interrupted = False
    phases: list[tuple[float, str]] = []
    signatures_ready = None
    recorder = None
    if record is not None:
        from .record import FlightRecorder
        recorder = FlightRecorder(record)
    tlog_path = recorder.tlog_path if recorder is not None else None
    forwarder = None
    try:
        if say is not None:
            say("starting firmware-sim; compiling kernels on a first run (~30 s), "
                "loading them from the cache after")
        warm_up(camera)                       # while the emulator warms up too
        ports = emulator.wait_ready(say=say)
        signatures_ready = compiled_signatures()
        if lockstep:
            clock = SteppedClock()
            client = VehicleClient(f"{ports['link-stable']},57600", clock=clock, ticker=False,
                                   tlog_path=tlog_path)
        else:
            client = VehicleClient(f"{ports['link-stable']},57600", tlog_path=tlog_path)
        with client:
            if forward:
                from .forward import Forwarder
                forwarder = Forwarder(forward, client)
            if not lockstep:
                client.wait_heartbeat(timeout_s=10)
            # The radio port is open before the video connects: in lockstep
            # the simulation starts when the video does.
            source = open_source(f"sitl:{ports['video']}", camera)
            if lockstep:
                source.attach_lockstep(LockstepPeer(client, clock))
            telemetry = None
            if rerun:
                from .telemetry import RerunTelemetry
                telemetry = RerunTelemetry(rerun, camera=camera,
                                           deck_half_size_m=_deck_half_size_m(scenario))
            # Every row kept: the summary's flow_rows (the flight ends with its mission).
            loop = FlightLoop(client, source, FlowPipeline(camera), vehicle, gains or FlowGains(),
                              mission, lockstep=lockstep, log_rows=None, telemetry=telemetry)
            if recorder is not None:
                recorder.attach(loop, source="sitl", scenario=str(scenario), seed=seed)
            flying = time.monotonic()
            ready_s = flying - start
            try:
                # Lockstep ends on simulated time alone (a wall-clock limit would
                # make a slow machine's run a different run); real time on the
                # wall clock from here, after both processes were ready.
                while lockstep or time.monotonic() - flying < max_time_s:
                    more = loop.step()
                    if loop.telemetry is not None:
                        _publish_truth(loop.telemetry, truth.latest())
                    name = loop.state.phase.value
                    t_v = client.host_to_vehicle_s(client.now_s()) if client.timesync_synced else 0.0
                    if not phases or phases[-1][1] != name:
                        phases.append((t_v, name))
                        if verbose:
                            print(f"{t_v:7.2f} {name}", file=sys.stderr, flush=True)
                    if not more or (lockstep and client.now_s() > max_time_s):
                        break
                    if (mission.mission == "hover" and name == Phase.HOVER.value
                            and t_v - phases[-1][0] >= mission.hover_s + 0.2):
                        break        # a hover mission hovers until told: here, hover_s
            except KeyboardInterrupt:
                interrupted = True
            flown_s = time.monotonic() - flying
            # In lockstep the last frame is left unanswered, so the emulator
            # stops exactly there (the same tick every run) instead of running on.
            source.close(ack=not lockstep)
            if loop.telemetry is not None:
                loop.telemetry.close()
            if forwarder is not None:
                forwarder.close()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        emu_summary = emulator.stop()
        # Every truth row the emulator sent is on the loopback: wait for them
        # all (by count, not by time), so the summary is the same every run.
        if emu_summary is not None:
            truth.wait_rows(emu_summary.get("truth_rows", 0), timeout_s=5.0)
        truth.close()
        if recorder is not None:
            recorder.close()
            recorder.write_truth(truth.table())
    emu_summary = emu_summary or {}
    touched = any(p == Phase.TOUCHDOWN.value for _, p in phases)
    table = truth.table()
    summary = summarise(table, phases, touched, time.monotonic() - start,
                        emu_summary.get("overruns"), _deck_half_size_m(scenario))
    summary["interrupted"] = interrupted
    summary["ticks"] = emu_summary.get("ticks")
    lat = emu_summary.get("latency", {})
    if "sim_ms_median" in lat:
        summary["latency_sim_ms"] = lat["sim_ms_median"]
        summary["latency_wall_ms"] = lat["wall_ms_median"]
    summary["jit_compiles_after_ready"] = {
        "emulator": emu_summary.get("jit_compiles_after_ready"),
        "groundstation": None if signatures_ready is None else compiled_signatures() - signatures_ready}
    summary["truth_rows_lost"] = max(0, emu_summary.get("truth_rows", 0) - truth.datagrams)
    summary["phases"] = [f"{t:.2f} {p}" for t, p in phases]
    summary["mission_log"] = list(loop.state.log) if loop else []
    summary["flow_rows"] = loop.log.rows if loop else []
    summary["truth"] = {k: v.tolist() for k, v in table.items()}
    summary["emulator"] = emu_summary
    summary["timing_s"] = _timing(ready_s, flown_s, loop, emu_summary)
    if recorder is not None:
        summary["recording"] = {"folder": str(recorder.folder), **recorder.counts()}
    if forwarder is not None:
        summary["forward"] = dict(forwarder.counters)
    if verbose:
        for line in emulator.stderr_tail:
            if line.startswith("firmware-sim:") and "preparing" not in line:
                print(line, file=sys.stderr)
    return summary


def _timing(ready_s, flown_s, loop, emu_summary: dict) -> dict:
    """Where the run's wall time went: start-up (both processes importing and
    loading their kernels), then the flight split by process and part."""
    if ready_s is None or flown_s is None or loop is None:
        return {}
    gs = loop.perceiver.timing_s
    out = {"startup": round(ready_s, 3), "flight": round(flown_s, 3),
           "groundstation": {"waiting_for_frames": round(gs["waiting_for_frames"], 3),
                             "flow": round(gs["flow"], 3),
                             "mission_control_link": round(flown_s - sum(gs.values()), 3)}}
    if "timing_s" in emu_summary:
        out["emulator"] = emu_summary["timing_s"]
    return out


# Fields of the summary that depend on the wall clock (everything else is the
# same for the same seed in lockstep).
WALL_CLOCK_FIELDS = ("wall_time_s", "latency_wall_ms", "deadline_misses", "interrupted", "timing_s")


def main(args) -> int:
    """Exit 0: it landed (a hover scenario: it hovered); 1: it did not; 2: it
    could not start (bad scenario, gains, --rerun, emulator); 128+N: stopped by
    signal N (SIGINT 130, SIGTERM 143) -- the summary is printed all the same."""
    try:
        scenario = flowland_configs.scenario(args.scenario)
        if args.rerun:
            from .telemetry import parse_target
            parse_target(args.rerun)          # a bad --rerun fails before anything starts
        gains = load(Path(args.gains), FlowGains) if args.gains else None
        mission = load(scenario / "mission.toml", MissionParams)   # named errors first
        scene = getattr(args, "scene", None)
        if scene is not None and not Path(scene).is_file():
            raise ValueError(f"--scene {scene}: no such file")
        if getattr(args, "record", None):
            from .record import check_folder
            check_folder(args.record)
        if getattr(args, "forward", None):
            from .forward import parse_forward
            parse_forward(args.forward)
    except (ValueError, OSError) as exc:
        print(f"groundstation sitl: {exc}", file=sys.stderr)
        return 2
    got = {}

    def on_signal(signum, _frame):
        got.setdefault("signal", signum)
        raise KeyboardInterrupt
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        summary = run(scenario, seed=args.seed, max_time_s=args.max_time, verbose=not args.json,
                      lockstep=args.lockstep, rerun=args.rerun, gains=gains,
                      record=getattr(args, "record", None),
                      forward=getattr(args, "forward", None),
                      extra_emulator_args=(("--scene", str(Path(scene).resolve()))
                                           if scene is not None else ()))
    except RuntimeError as exc:                       # the emulator would not start
        print(f"groundstation sitl: {exc}", file=sys.stderr)
        return 2
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    if summary["interrupted"]:
        got.setdefault("signal", signal.SIGINT)
    if args.json:
        print(json.dumps({k: v for k, v in summary.items()
                          if k not in ("mission_log", "flow_rows", "truth", "emulator")},
                         default=str))
    else:
        for k, v in summary.items():
            if k not in ("flow_rows", "truth", "emulator"):
                print(f"{k}: {v}")
    if "signal" in got:
        return 128 + int(got["signal"])
    # The scenario's own mission decides what success is (not the schema default).
    # A landing ends with the gear on the deck, not on the floor beside it.
    ok = (summary["touched_down"] and summary["on_deck"] is not False) or (
        mission.mission == "hover" and summary["hover_drift_m"] is not None)
    return 0 if ok else 1
