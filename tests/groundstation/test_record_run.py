"""``groundstation run --record DIR --rerun save:...`` against a real-time ``firmware-sim``:
the hardware command records the same way; a real-time recording replays bit-identically
from the inputs its table kept (and the tlog-rebuilt inputs are compared with them)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from groundstation.record import open_recording
from groundstation.replay import replay
from groundstation.sitl import Emulator

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow


def test_run_records_a_real_time_flight(tmp_path):
    config = tmp_path / "gs.toml"
    config.write_text("[mission]\nhover_s = 2.0\n")
    folder, rrd = tmp_path / "rec", tmp_path / "live.rrd"
    emu = Emulator([sys.executable, "-m", "firmware_sim.cli", "--video", "0",
                    "--video-latency-ms", "40", "--seed", "3"])
    try:
        ports = emu.wait_ready()
        proc = subprocess.run(
            [sys.executable, "-m", "groundstation", "run", "--connect",
             f"{ports['link-stable']},57600", "--video", f"sitl:{ports['video']}", "--mission",
             "hover", "--json", "--config", str(config), "--max-time", "20", "--record",
             str(folder), "--rerun", f"save:{rrd}"],
            stdin=subprocess.DEVNULL, capture_output=True, text=True, cwd=ROOT, timeout=300)
    finally:
        emu.stop()
    # the flight's outcome is not what is tested here (a real-time flight on a loaded machine
    # can end in a failsafe): that it was recorded whole, and replays, is
    assert proc.returncode in (0, 1), proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert "HOVER" in " ".join(summary["phases"]), summary["phases"]
    rec = open_recording(folder)
    assert rec.complete and not rec.meta["lockstep"] and rec.meta["source"].startswith("sitl:")
    assert len(rec.rows) >= summary["frames"] > 200
    assert sum(r["frame_seq"] is not None for r in rec.rows) == summary["frames"]
    res = replay(folder)                          # auto: a real-time recording -> the table
    s = res.summary
    assert s["inputs"] == "table" and s["setpoints_compared"] > 100
    assert s["identical"] == s["setpoints_compared"], s
    assert s["input_attitude_max_diff_deg"] < 0.5      # the tlog agrees, a message or two late
    assert rrd.stat().st_size > 100_000              # the live view was written alongside
