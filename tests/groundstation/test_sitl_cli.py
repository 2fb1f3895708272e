"""`groundstation sitl` refuses bad input before it starts anything, naming what was wrong."""
import subprocess
import sys
from pathlib import Path

import pytest

SCENARIO = Path(__file__).resolve().parents[2] / "configs" / "scenarios" / "land_static"


def sitl(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "groundstation", "sitl", *args],
                          capture_output=True, text=True, timeout=timeout)


def test_not_a_scenario_folder(tmp_path):
    r = sitl("--scenario", str(tmp_path))
    assert r.returncode == 2 and "is not a scenario folder" in r.stderr


def test_bad_rerun_target():
    r = sitl("--scenario", str(SCENARIO), "--rerun", "nowhere")
    assert r.returncode == 2 and "--rerun" in r.stderr and "nowhere" in r.stderr


def test_bad_gains_file_names_the_file_and_the_key(tmp_path):
    bad = tmp_path / "gains.toml"
    bad.write_text("kp_n_s = [1.0, 1.0]\n")
    r = sitl("--scenario", str(SCENARIO), "--gains", str(bad))
    assert r.returncode == 2 and "gains.toml" in r.stderr and "kp_n_s" in r.stderr


@pytest.mark.parametrize("text, key", [("mission = \"fly\"\n", "mission"),
                                       ("hover_s = -1.0\n", "hover_s")])
def test_bad_mission_file_names_the_key(tmp_path, text, key):
    (tmp_path / "world.toml").write_text((SCENARIO / "world.toml").read_text())
    (tmp_path / "mission.toml").write_text(text)
    r = sitl("--scenario", str(tmp_path))
    assert r.returncode == 2 and "mission.toml" in r.stderr and key in r.stderr
