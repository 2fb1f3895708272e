"""``groundstation sitl``: fly the mission against ``firmware-sim`` in its own process.

The emulator is started as a subprocess; the ground station reaches it only
as it would reach hardware: the MAVLink link over the emulated XBee pair's
pseudo-terminal and the video over the SITL video socket.  The emulator's
ground-truth side channel (UDP) is read for the summary only; no controller
sees it.

Scenarios are folders in ``configs/scenarios/``: ``world.toml`` (what the
emulator flies in) and ``mission.toml`` (:class:`groundstation.mission.MissionParams`).
"""
from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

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

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


class TruthRecorder:
    """The emulator's ground truth, keyed by sim time (s)."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # Lockstep runs many times faster than real time: room for bursts.
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self._codec = make_codec(255, 199)
        self.rows: dict[int, dict] = {}
        self._att = None
        self._latest: int | None = None     # time_usec of the newest complete row
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop:
            try:
                data = self.sock.recv(8192)
            except OSError:
                continue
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
                        self._latest = m.time_usec

    def latest(self) -> dict | None:
        """The newest complete truth row (for live telemetry), or None."""
        key = self._latest
        return None if key is None else dict(self.rows[key], t=key * 1e-6)

    def table(self) -> dict[str, np.ndarray]:
        keys = sorted(k for k, v in self.rows.items() if len(v) >= 5)   # complete rows
        t = np.array(keys) * 1e-6
        get = lambda name: np.array([self.rows[k][name] for k in keys])  # noqa: E731
        out = {"t": t, "pos": get("TRUTH_POS"), "vel": get("TRUTH_VEL"), "deck": get("TRUTH_DECK"),
               "centre": get("TRUTH_DCEN")}
        out["att"] = np.array([self.rows[k]["ATT"] for k in keys]).reshape(-1, 3)
        return out

    def close(self):
        self._stop = True
        self._thread.join(1)
        self.sock.close()


def summarise(truth: dict, phases: list[tuple[float, str]], touched: bool, wall_s: float,
              deadline_misses: int | None) -> dict:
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
    tel.heights(row["t"], true_m=-pos[2] - deck[0])
    tel.positions(row["t"], true_ned=(pos[0] - centre[0], pos[1] - centre[1], pos[2] + deck[0]))


def _start_emulator(cmd: list[str]) -> tuple[subprocess.Popen, dict[str, str]]:
    """Start ``firmware-sim`` and read the ports it prints (``name: value`` lines)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ports: dict[str, str] = {}
    wanted = ("link-stable", "video")
    while not all(k in ports for k in wanted):
        line = proc.stdout.readline()
        if not line:
            _, err = proc.communicate(timeout=10)
            raise RuntimeError("firmware-sim exited before it was ready:\n" + err.strip()[-2000:])
        name, _, value = line.partition(":")
        if value.strip():
            ports[name.strip()] = value.split()[0]
    return proc, ports


def run(scenario: Path, seed: int = 0, max_time_s: float = 120.0, verbose: bool = False,
        lockstep: bool = False, video_latency_ms: float = 40.0, compute_ms: float = 10.0,
        gains: FlowGains | None = None, rerun: str | None = None) -> dict:
    """Fly the scenario's mission against ``firmware-sim`` in its own process.

    ``max_time_s`` bounds the wall-clock time; in lockstep the mission also
    ends after ``max_time_s`` of simulated time.
    """
    mission = load(scenario / "mission.toml", MissionParams)
    vehicle = load(CONFIGS / "vehicle.toml", Vehicle)
    camera = load(CONFIGS / "camera.toml", CameraParams)
    truth = TruthRecorder()
    cmd = [sys.executable, "-m", "firmware_sim.cli", "--seed", str(seed), "--video", "0",
           "--video-latency-ms", str(video_latency_ms), "--truth-udp", str(truth.port),
           "--world", str(scenario / "world.toml")]
    if lockstep:
        cmd += ["--lockstep", "--compute-ms", str(compute_ms)]
    start = time.monotonic()
    proc, ports = _start_emulator(cmd)
    loop = None
    phases: list[tuple[float, str]] = []
    try:
        if lockstep:
            clock = SteppedClock()
            client = VehicleClient(f"{ports['link-stable']},57600", clock=clock, ticker=False)
        else:
            client = VehicleClient(f"{ports['link-stable']},57600")
        with client:
            if not lockstep:
                client.wait_heartbeat(timeout_s=10)
            # The radio port is open before the video connects: in lockstep
            # the simulation starts when the video does.
            source = open_source(f"sitl:{ports['video']}", camera)
            if lockstep:
                source.attach_lockstep(LockstepPeer(client, clock))
            loop = FlightLoop(client, source, FlowPipeline(camera), vehicle, gains or FlowGains(),
                              mission, lockstep=lockstep)
            if rerun:
                from .telemetry import RerunTelemetry
                loop.telemetry = RerunTelemetry(rerun)
            while time.monotonic() - start < max_time_s:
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
            # The last truth samples are in flight on UDP.  In lockstep the
            # last frame is left unanswered, so the emulator stops exactly
            # there (the same tick every run) instead of running on a frame.
            time.sleep(0.3)
            source.close(ack=not lockstep)
            if loop.telemetry is not None:
                loop.telemetry.close()
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=10)
        truth.close()
    touched = any(p == Phase.TOUCHDOWN.value for _, p in phases)
    misses = ticks = None
    latency = {}
    for line in err.splitlines():
        if line.startswith("ticks:"):
            ticks = int(line.split()[1])
            misses = int(line.split("overruns:")[1].split()[0])
        elif line.startswith("latency:") and "median" in line:
            f = line.split()
            latency = {"latency_sim_ms": float(f[f.index("sim_ms") + 2]),
                       "latency_wall_ms": float(f[f.index("wall_ms") + 2])}
        elif line.startswith("firmware-sim:") and verbose:
            print(line, file=sys.stderr)
    table = truth.table()
    summary = summarise(table, phases, touched, time.monotonic() - start, misses)
    summary["ticks"] = ticks
    summary.update(latency)
    summary["phases"] = [f"{t:.2f} {p}" for t, p in phases]
    summary["mission_log"] = list(loop.state.log) if loop else []
    summary["flow_rows"] = loop.log.rows if loop else []
    summary["truth"] = {k: v.tolist() for k, v in table.items()}
    return summary


def main(args) -> int:
    scenario = Path(args.scenario)
    if not (scenario / "world.toml").exists() or not (scenario / "mission.toml").exists():
        print(f"groundstation sitl: {scenario} is not a scenario folder "
              "(needs world.toml and mission.toml)", file=sys.stderr)
        return 2
    if args.rerun:
        from .telemetry import parse_target
        parse_target(args.rerun)          # a bad --rerun fails before anything starts
    gains = load(Path(args.gains), FlowGains) if args.gains else None
    load(scenario / "mission.toml", MissionParams)    # named errors before anything starts
    try:
        summary = run(scenario, seed=args.seed, max_time_s=args.max_time, verbose=not args.json,
                      lockstep=args.lockstep, rerun=args.rerun, gains=gains)
    except RuntimeError as exc:                       # the emulator would not start
        print(f"groundstation sitl: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({k: v for k, v in summary.items() if k not in ("mission_log", "flow_rows", "truth")}))
    else:
        for k, v in summary.items():
            if k not in ("flow_rows", "truth"):
                print(f"{k}: {v}")
    # The scenario's own mission decides what success is (not the schema default).
    hover_only = load(scenario / "mission.toml", MissionParams).mission == "hover"
    ok = summary["touched_down"] or (hover_only and summary["hover_drift_m"] is not None)
    return 0 if ok else 1

