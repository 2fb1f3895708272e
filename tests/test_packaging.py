"""A wheel that works (issue 10): configs inside the package, both commands from any folder.

The wheel is built from this checkout and installed, without its
dependencies, into a new virtual environment; the dependencies are made
visible from the test's own environment by a plain path entry (a ``.pth``
line, which Python does not scan for further ``.pth`` files, so this
checkout's editable install cannot leak in).  Every command then runs from a
folder outside the repository: if a file were still found relative to the
source tree, it would fail there.  The installed kernels are new paths to
numba, so this is also a cold-cache run of both processes.
"""
from __future__ import annotations

import json
import os
import site
import subprocess
import sys
import tomllib
import venv
from pathlib import Path

import pytest
from setuptools import find_packages

ROOT = Path(__file__).resolve().parents[1]


def test_the_package_list_names_every_package():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = set(find_packages(str(ROOT), include=["flightmath*", "firmware_sim*", "groundstation*"]))
    assert found <= listed, found - listed
    assert "flowland_configs" in listed


def test_scenarios_resolve_by_name_and_by_path(tmp_path):
    import flowland_configs as c
    assert c.scenario("land_sine") == c.DIR / "scenarios" / "land_sine"
    assert c.scenario("configs/scenarios/land_sine").name == "land_sine"
    (tmp_path / "world.toml").write_text("")
    (tmp_path / "mission.toml").write_text("")
    assert c.scenario(tmp_path) == tmp_path                  # a user's folder wins
    with pytest.raises(ValueError, match="land_static"):
        c.scenario("no_such_scenario")


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    dist = tmp / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                    "-w", str(dist), str(ROOT)], check=True, capture_output=True, text=True,
                   timeout=600)
    wheel = next(dist.glob("flowland-*.whl"))
    env_dir = tmp / "venv"
    venv.create(env_dir, with_pip=False)
    py = env_dir / "bin" / "python"
    target = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                            check=True, capture_output=True, text=True).stdout.strip()
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", target,
                    str(wheel)], check=True, capture_output=True, text=True, timeout=600)
    (Path(target) / "test-deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    elsewhere = tmp / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    env["PATH"] = f"{env_dir / 'bin'}:{env.get('PATH', '')}"
    return py, target, elsewhere, env


def _run(installed, *args, timeout=600):
    py, _, cwd, env = installed
    return subprocess.run([str(py), *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.slow
def test_the_wheel_carries_its_configs(installed):
    r = _run(installed, "-c", "import flowland_configs, firmware_sim, groundstation; "
                              "print(flowland_configs.DIR); print(firmware_sim.__file__)")
    assert r.returncode == 0, r.stderr
    cfg_dir, fw_file = r.stdout.split()
    assert cfg_dir.startswith(installed[1]) and fw_file.startswith(installed[1])
    assert not cfg_dir.startswith(str(ROOT))
    assert {p.name for p in Path(cfg_dir, "scenarios").iterdir() if p.is_dir()} >= {
        "land_static", "land_sine", "land_sum_of_sines", "hover_static", "land_moving_deck"}


@pytest.mark.slow
def test_firmware_sim_demo_from_the_wheel(installed):
    r = _run(installed, "-m", "firmware_sim.cli", "demo", "--json", "--hover-s", "2")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["disarmed_at_end"] and s["final_mode"] == "LAND"


@pytest.mark.slow
def test_groundstation_sitl_lockstep_from_the_wheel(installed):
    r = _run(installed, "-m", "groundstation", "sitl", "--lockstep", "--json",
             "--scenario", "hover_static", "--max-time", "12")
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert any(p.endswith("HOVER") for p in s["phases"]), s
    assert s["jit_compiles_after_ready"] == {"emulator": 0, "groundstation": 0}
