"""Loop latency, measured on the vehicle side: camera exposure -> setpoint applied.

The ground station stamps each SET_ATTITUDE_TARGET with the vehicle time of
the frame it answers (``time_boot_ms``); the endpoint logs when it applied
each one (:attr:`Endpoint.setpoint_log`).  This log adds the wall-clock side:
when each frame was exposed and when each setpoint was applied, so the
latency comes out in both simulated and wall time (in real time they agree;
in lockstep the simulated one is what the vehicle flies with).
"""
from __future__ import annotations

import time

import numpy as np


class LatencyLog:
    def __init__(self, endpoint):
        self.endpoint = endpoint
        self.capture_wall: dict[int, float] = {}
        self.applied: dict[int, tuple[int, float]] = {}   # ref ms -> (applied ms, wall)

    def captured(self, t_capture_s: float) -> None:
        self.capture_wall[int(round(t_capture_s * 1000))] = time.monotonic()

    def after_tick(self) -> None:
        log = self.endpoint.setpoint_log      # drained here
        if not log:
            return
        now = time.monotonic()
        while log:
            ref, applied = log.popleft()
            self.applied.setdefault(ref, (applied, now))    # first application only

    def summary(self) -> str:
        sim, wall = [], []
        for ref, (applied, t_wall) in self.applied.items():
            if ref in self.capture_wall:
                sim.append(applied - ref)
                wall.append((t_wall - self.capture_wall[ref]) * 1000.0)
        if not sim:
            return "latency: no setpoints answered a frame"
        s, w = np.array(sim, float), np.array(wall)
        return (f"latency: setpoints {len(s)} sim_ms median {np.median(s):.1f} p95 "
                f"{np.percentile(s, 95):.1f} wall_ms median {np.median(w):.1f} p95 "
                f"{np.percentile(w, 95):.1f}")
