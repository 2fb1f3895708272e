"""The whole mission, two processes, the real links (issue 5's "what must be shown").

Every flight here is ``groundstation sitl``'s own code path: ``firmware-sim``
started as a subprocess, MAVLink over the emulated XBee pseudo-terminals,
frames over the SITL video socket, in lockstep (the emulator steps when the
ground station has answered a frame; see flightmath/video_wire.py) so a seed
is one exact run.  Truth comes from the emulator's UDP side channel and is
used for judging only.  One flight runs in real time, for the deadline misses.
"""
from __future__ import annotations

import dataclasses
import os
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import pytest

from groundstation import sitl
from groundstation.control.flow_control import FlowGains

SCENARIOS = Path(__file__).resolve().parent.parent / "configs" / "scenarios"
WALL_CLOCK_KEYS = sitl.WALL_CLOCK_FIELDS + ("emulator",)   # the only fields a rerun may change
pytestmark = pytest.mark.slow

FIXED_GAIN = {"landing_k_1_s": 5.0, "landing_pole_1_s": 0.0}   # (4.30) without the schedule
# Ten seeds here (the 19 of 20 is flown per library surface, 20 seeds each, by
# benchmarks/bench_land_surfaces.py: the README's table); twenty cost CI ~4 minutes.
SUM_OF_SINES_SEEDS = range(10)

# Each test's lockstep flights: name -> (scenario, seed, FlowGains fields or None, telemetry,
# simulated seconds at most).
# A lockstep flight is the same flight however loaded the machine is, so the
# module flies every selected test's flights at once (``flights``) and the
# tests judge them; only the real-time flight, which the load would disturb,
# flies alone, after them.
STATIC = ("land_static", 0, None, False, 120.0)
FLIGHTS = {
    "test_hover_40_s_over_a_static_platform": {"hover": ("hover_static", 0, None, False, 120.0)},
    "test_landing_on_a_static_platform": {"static": STATIC},
    # The fixed gain never lands: from 18 s on it hangs at 0.25-0.6 m, oscillating; 50 s
    # holds everything the test judges.
    "test_a_fixed_landing_gain_oscillates_near_the_deck_and_the_schedule_does_not": {
        "static": STATIC, "fixed": ("land_static", 0, FIXED_GAIN, False, 50.0)},
    "test_the_same_seed_twice_is_the_same_flight_and_telemetry_records_it": {
        "static": STATIC, "static_rerun": ("land_static", 0, None, True, 120.0)},
    "test_landing_on_the_oscillating_platform_without_a_bounce": {
        "sine": ("land_sine", 0, None, False, 120.0)},
    "test_landing_on_a_deck_moving_sideways": {"moving": ("land_moving_deck", 0, None, False, 120.0)},
    "test_sum_of_sines_ten_seeds": {f"sos{k}": ("land_sum_of_sines", k, None, False, 120.0)
                                       for k in SUM_OF_SINES_SEEDS},
}


def fly(name: str, seed: int = 0, lockstep: bool = True, max_time_s: float = 120.0,
        gains=None, rerun: str | None = None) -> dict:
    return sitl.run(SCENARIOS / name, seed=seed, lockstep=lockstep, max_time_s=max_time_s,
                    gains=gains, rerun=rerun)


def _fly_job(job: tuple) -> tuple[str, dict]:
    key, (scenario, seed, gains, telemetry, max_time_s), rrd = job
    g = dataclasses.replace(FlowGains(), **gains) if gains else None
    return key, fly(scenario, seed, max_time_s=max_time_s, gains=g,
                    rerun=f"save:{rrd}" if telemetry else None)


@pytest.fixture(scope="module")
def flights(request, tmp_path_factory):
    """Every lockstep flight the selected tests of this module judge, flown side
    by side (cores + 1 at a time: each flight is two processes that mostly take
    turns), as ``{name: summary}``; a telemetry flight's recording is in
    ``rrd_path``."""
    selected = {item.name for item in request.session.items if item.module is request.module}
    wanted = {}
    for test, jobs in FLIGHTS.items():
        if test in selected:
            wanted.update(jobs)
    rrd = tmp_path_factory.mktemp("telemetry") / "flight.rrd"
    workers = min(len(wanted), (os.cpu_count() or 1) + 1) or 1
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        out = dict(pool.map(_fly_job, [(k, spec, rrd) for k, spec in wanted.items()]))
    out["rrd_path"] = rrd
    return out


def descent_jitter(run: dict, low_m: float, high_m: float) -> float:
    """RMS of the true vertical speed about its 1 s moving mean while the
    height above the deck is in (low, high] during LAND: an oscillation's size."""
    t = np.array(run["truth"]["t"])
    pos, deck = np.array(run["truth"]["pos"]), np.array(run["truth"]["deck"])
    h, vz = -pos[:, 2] - deck[:, 0], np.array(run["truth"]["vel"])[:, 2]
    t_land = next(float(p.split()[0]) for p in run["phases"] if p.endswith(" LAND"))
    v = vz[(t > t_land) & (h > low_m) & (h <= high_m)]
    assert len(v) > 30, "too little of the descent in that band"
    return float(np.std(v - np.convolve(v, np.ones(25) / 25, "same")))


def _summary(run: dict) -> dict:
    return {k: v for k, v in run.items() if k not in ("flow_rows", "truth", "mission_log", "emulator")}


def test_hover_40_s_over_a_static_platform(flights):
    s = flights["hover"]
    hover = [p for p in s["phases"] if p.endswith(" HOVER")]
    assert len(hover) == 1 and not s["touched_down"], _summary(s)   # no hold, no landing
    assert s["sim_time_s"] - float(hover[0].split()[0]) >= 40.0
    assert s["hover_drift_m"] <= 0.10, _summary(s)
    assert s["height_rmse_m"] <= 0.05, _summary(s)


def test_landing_on_a_static_platform(flights):
    s = flights["static"]
    assert s["touched_down"] and s["touchdown_rel_speed_m_s"] <= 0.15, _summary(s)
    # Height above the deck falls monotonically after the first second of
    # descent (truth at 25 Hz; 2 mm is below anything a foot would feel).
    assert s["descent_max_rise_m"] <= 0.002, _summary(s)
    assert s["bounce_m"] <= 0.005, _summary(s)
    assert s["phases"][-1].endswith("DONE")
    # Ready meant ready: no kernel compiled in either process once the flight began.
    assert s["jit_compiles_after_ready"] == {"emulator": 0, "groundstation": 0}


def test_a_fixed_landing_gain_oscillates_near_the_deck_and_the_schedule_does_not(flights):
    """(4.30) linearised: v' = -k (v/h - w*), pole -k/h.  A fixed k that is
    smooth at 1 m (pole 5 1/s) has its pole at 10-33 1/s below 0.5 m, where
    the loop's ~60 ms of delay (video, compute, radio) makes it oscillate --
    what the thesis saw in flight (5.2.3).  k(h) = min(k, 2.5 h) does not."""
    fixed = flights["fixed"]
    assert descent_jitter(fixed, 0.8, 1.2) < 0.05                    # fine up high
    assert descent_jitter(fixed, 0.25, 0.6) > 0.15                   # oscillating low
    for band in ((0.8, 1.2), (0.4, 0.6), (0.25, 0.4), (0.15, 0.25)):
        assert descent_jitter(flights["static"], *band) < 0.02, band   # scheduled: smooth


def test_the_same_seed_twice_is_the_same_flight_and_telemetry_records_it(flights):
    """The rerun also records live telemetry (which must not change the flight);
    the two flew side by side, in different processes."""
    from tests.groundstation.rrd_read import read_rrd, scalars
    again = flights["static_rerun"]
    first = {k: v for k, v in flights["static"].items() if k not in WALL_CLOCK_KEYS}
    second = {k: v for k, v in again.items() if k not in WALL_CLOCK_KEYS}
    assert _summary(first) == _summary(second)
    assert first["flow_rows"] == second["flow_rows"]   # every frame's flow, bit for bit
    assert first["truth"] == second["truth"]
    rec = read_rrd(flights["rrd_path"])
    for entity in ("camera/image", "camera/image/points", "control/thrust_n", "height/sonar",
                   "height/flow", "height/true", "position/true/x", "motors/1", "link/rx_Bps",
                   "mission/phase", "world/vehicle", "attitude/roll_deg"):
        assert "/" + entity in rec, entity
    wz = scalars(rec, "flow/w/z")
    flown = [(round(r["t_frame"], 9), r["w"][2]) for r in again["flow_rows"]
             if r.get("w") and not r.get("bridged")]      # a bridged w is no measurement
    assert len(flown) > 500
    for t, w in flown:                 # what the laws flew on is what the recording shows
        assert wz[t] == pytest.approx(w, abs=1e-9)


def test_landing_on_the_oscillating_platform_without_a_bounce(flights):
    s = flights["sine"]                                    # z_G = 0.1 sin(0.6 pi t)
    assert s["touched_down"] and s["touchdown_rel_speed_m_s"] <= 0.2, _summary(s)
    assert s["bounce_m"] <= 0.01, _summary(s)             # the gear stays on the deck


def test_landing_on_a_deck_moving_sideways(flights):
    s = flights["moving"]                                  # 0.2 m/s horizontally
    assert s["touched_down"] and s["touchdown_rel_speed_m_s"] <= 0.15, _summary(s)
    assert s["hover_drift_m"] <= 0.10, _summary(s)        # relative to the moving deck


def test_sum_of_sines_ten_seeds(flights):
    runs = {k: _summary(flights[f"sos{k}"]) for k in SUM_OF_SINES_SEEDS}
    speeds = {seed: r["touchdown_rel_speed_m_s"] for seed, r in runs.items()}
    good = [seed for seed, r in runs.items()
            if r["touched_down"] and r["touchdown_rel_speed_m_s"] is not None
            and r["touchdown_rel_speed_m_s"] <= 0.25]
    assert len(good) >= 9, speeds                        # 19 of 20, on ten


def test_a_real_time_mission_misses_under_one_percent_of_deadlines():
    s = fly("land_static", lockstep=False, max_time_s=90.0)
    assert s["touched_down"], _summary(s)
    assert s["deadline_misses"] is not None and s["ticks"] > 2500
    assert s["deadline_misses"] / s["ticks"] < 0.01, _summary(s)
    assert 40.0 <= s["latency_sim_ms"] <= 150.0            # 40 ms video + compute + radio
