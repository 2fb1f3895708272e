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
from .mission import MissionParams, Phase
from .video.sources import open_source

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


class TruthRecorder:
    """The emulator's ground truth, keyed by sim time (s)."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self._codec = make_codec(255, 199)
        self.rows: dict[int, dict] = {}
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
                if kind == "DEBUG_VECT":
                    self.rows.setdefault(m.time_usec, {})[m.name] = (m.x, m.y, m.z)
                elif kind == "SIM_STATE" and self.rows:
                    self.rows[max(self.rows)]["ATT"] = (m.roll, m.pitch, m.yaw)

    def table(self) -> dict[str, np.ndarray]:
        keys = sorted(k for k, v in self.rows.items() if len(v) >= 4)
        t = np.array(keys) * 1e-6
        get = lambda name: np.array([self.rows[k][name] for k in keys])  # noqa: E731
        out = {"t": t, "pos": get("TRUTH_POS"), "vel": get("TRUTH_VEL"), "deck": get("TRUTH_DECK"),
               "centre": get("TRUTH_DCEN")}
        out["att"] = np.array([self.rows[k].get("ATT", (0.0, 0.0, 0.0)) for k in keys])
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
    out = {"touched_down": bool(touched), "touchdown_rel_speed_m_s": None, "hover_drift_m": None,
           "height_rmse_m": None, "max_tilt_deg": None, "sim_time_s": round(float(t[-1]), 2) if len(t) else 0.0,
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
        last_air = np.flatnonzero(airborne)[-1]
        if last_air + 1 < len(t):
            k = last_air
            rel_v = vel[k, 2] + deck[k, 1]                # NED down speed minus the deck's
            out["touchdown_rel_speed_m_s"] = round(float(rel_v), 4)
    return out


def run(scenario: Path, seed: int = 0, max_time_s: float = 120.0, verbose: bool = False) -> dict:
    mission = load(scenario / "mission.toml", MissionParams)
    vehicle = load(CONFIGS / "vehicle.toml", Vehicle)
    camera = load(CONFIGS / "camera.toml", CameraParams)
    truth = TruthRecorder()
    cmd = [sys.executable, "-m", "firmware_sim.cli", "--seed", str(seed), "--video", "0",
           "--truth-udp", str(truth.port), "--world", str(scenario / "world.toml")]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    start = time.monotonic()
    try:
        lines = [proc.stdout.readline() for _ in range(3)]
        link = next(ln.split()[1] for ln in lines if ln.startswith("link-stable:"))
        video = next(ln.split()[1] for ln in lines if ln.startswith("video:"))
        with VehicleClient(f"{link},57600") as client:
            client.wait_heartbeat(timeout_s=10)
            client.request_streams()
            source = open_source(f"sitl:{video}", camera)
            loop = FlightLoop(client, source, FlowPipeline(camera), vehicle, FlowGains(), mission)
            phases: list[tuple[float, str]] = []
            while time.monotonic() - start < max_time_s:
                more = loop.step()
                name = loop.state.phase.value
                if not phases or phases[-1][1] != name:
                    t_v = client.host_to_vehicle_s(client.now_s()) if client.timesync_synced else 0.0
                    phases.append((t_v, name))
                    if verbose:
                        print(f"{t_v:7.2f} {name}", file=sys.stderr, flush=True)
                if not more:
                    break
            source.close()
            touched = any(p == Phase.TOUCHDOWN.value for _, p in phases)
        time.sleep(0.3)
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=10)
        truth.close()
    misses = None
    for line in err.splitlines():
        if line.startswith("ticks:"):
            misses = int(line.split("overruns:")[1])
    summary = summarise(truth.table(), phases, touched, time.monotonic() - start, misses)
    summary["phases"] = [f"{t:.2f} {p}" for t, p in phases]
    summary["mission_log"] = list(loop.state.log)
    summary["flow_rows"] = loop.log.rows
    return summary


def main(args) -> int:
    scenario = Path(args.scenario)
    if not (scenario / "world.toml").exists() or not (scenario / "mission.toml").exists():
        print(f"groundstation sitl: {scenario} is not a scenario folder "
              "(needs world.toml and mission.toml)", file=sys.stderr)
        return 2
    summary = run(scenario, seed=args.seed, max_time_s=args.max_time, verbose=not args.json)
    if args.json:
        print(json.dumps({k: v for k, v in summary.items() if k not in ("mission_log", "flow_rows")}))
    else:
        for k, v in summary.items():
            if k != "flow_rows":
                print(f"{k}: {v}")
    # The scenario's own mission decides what success is (not the schema default).
    hover_only = load(scenario / "mission.toml", MissionParams).mission == "hover"
    ok = summary["touched_down"] or (hover_only and summary["hover_drift_m"] is not None)
    return 0 if ok else 1

