"""``groundstation report`` on a recorded SITL flight: the page exists, references its
PNGs, each of them a real, non-blank image; the counts it states are the recording's."""
from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from groundstation import sitl
from groundstation.cli import main as cli_main
from groundstation.record import open_recording

SCENARIOS = Path(__file__).resolve().parents[2] / "configs" / "scenarios"
EXPECTED = {"flow.png", "height.png", "attitude.png", "thrust.png", "gains.png", "integral.png",
            "flow_quality.png", "invalid_reasons.png", "latency.png", "motors.png", "link.png",
            "firmware.png"}


@pytest.mark.slow
def test_the_report_of_a_sitl_flight(tmp_path, capsys):
    folder = tmp_path / "rec"
    sitl.run(SCENARIOS / "hover_static", seed=1, lockstep=True, max_time_s=9.0, record=folder)
    assert cli_main(["report", str(folder)]) == 0
    page = Path(capsys.readouterr().out.strip())
    assert page == folder / "report" / "index.html" and page.is_file()
    text = page.read_text()
    images = re.findall(r"<img src='([^']+)'", text)
    assert set(images) == EXPECTED
    for name in images:
        path = page.parent / name
        data = path.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000, name
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        assert img is not None and img.shape[0] > 150 and img.shape[1] > 500, name
        assert np.std(img) > 5, f"{name} is blank"
    rec = open_recording(folder)
    frames = sum(r["frame_seq"] is not None for r in rec.rows)
    assert f"<td>{len(rec.rows)} / {frames}</td>" in text
    assert "HOVER" in text and "true (SITL)" not in text     # legend text lives in the PNGs
    # the firmware's status texts, from the tlog (firmware-sim says these on arming)
    assert "Arming motors" in text and "Mode GUIDED_NOGPS" in text


def test_report_on_a_bad_folder_names_it(tmp_path, capsys):
    assert cli_main(["report", str(tmp_path / "nothing")]) == 2
    assert "no such recording folder" in capsys.readouterr().err


def test_findings_name_a_vehicle_that_left_guided_while_the_mission_flew_on():
    """The failure a real-time flight on a loaded machine showed here: a setpoint-timeout
    failsafe put the vehicle in ALT_HOLD and the mission flew LAND on for a minute."""
    from groundstation.report import findings
    t = [0.04 * k for k in range(200)]

    def row(k, mode):
        return {"on_flow": 20 <= k < 180, "mode": mode, "phase": "LAND", "latency_s": 0.05}
    brief = [row(k, "ALT_HOLD" if 20 <= k < 45 else "GUIDED_NOGPS") for k in range(200)]
    assert findings(t, brief, []) == []                      # 1 s: a heartbeat's lag
    long = [row(k, "ALT_HOLD" if k >= 60 else "GUIDED_NOGPS") for k in range(200)]
    long[100]["latency_s"] = 0.41
    found = findings(t, long, [(2.4, 6, "Failsafe: setpoint timeout, level and ALT_HOLD")])
    assert found[0].startswith("from 2.40 s for 4.8 s the vehicle was in ALT_HOLD while the "
                               "mission flew LAND")
    assert found[1] == "2.40 s: firmware: Failsafe: setpoint timeout, level and ALT_HOLD"
    assert found[2].startswith("1 frames reached the loop more than 0.2 s after capture "
                               "(worst 0.41 s)")
