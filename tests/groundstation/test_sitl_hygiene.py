"""``groundstation sitl`` as a process: it ends its emulator however it is stopped (issue 11, item 8).

SIGTERM or SIGINT in flight: the emulator is stopped, its radio folder
removed, the summary printed with ``interrupted``, and the exit code is
128 + the signal (never 0, which means "it landed").  SIGKILL (nothing can
be caught): the emulator dies with its parent all the same (PR_SET_PDEATHSIG).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

pytestmark = pytest.mark.slow


def _children(pid: int) -> list[int]:
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{task}/children") as f:
            out += [int(x) for x in f.read().split()]
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


class _Flight:
    """``groundstation sitl --lockstep`` with its TMPDIR in ``tmp``; stderr lines watched."""

    def __init__(self, tmp, scenario="hover_static"):
        env = {**os.environ, "TMPDIR": str(tmp)}
        self.tmp = tmp
        self.proc = subprocess.Popen([sys.executable, "-m", "groundstation", "sitl", "--lockstep",
                                      "--scenario", scenario, "--max-time", "200"],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env=env)
        self.err: list[str] = []
        self._out: list[str] = []
        self._t = [threading.Thread(target=lambda: self.err.extend(self.proc.stderr), daemon=True),
                   threading.Thread(target=lambda: self._out.append(self.proc.stdout.read()),
                                    daemon=True)]
        for t in self._t:
            t.start()

    def wait_phase(self, name: str, timeout_s: float = 240.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(line.split()[-1:] == [name] for line in list(self.err)):
                return
            assert self.proc.poll() is None, "".join(self.err)[-2000:]
            time.sleep(0.05)
        raise AssertionError(f"no {name} phase: " + "".join(self.err)[-2000:])

    def finish(self, timeout_s: float = 60.0) -> str:
        """Its stdout once it has exited.  Not ``communicate()``: that reads stderr too, against
        the watcher thread (two readers of one pipe; the thread then died on a closed file)."""
        self.proc.wait(timeout_s)
        for t in self._t:
            t.join(timeout_s)
        return "".join(self._out)

    def radio_folders(self) -> list[str]:
        return [p for p in os.listdir(self.tmp) if p.startswith("radio-")]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_in_flight_stops_the_emulator_and_says_so(tmp_path, sig):
    f = _Flight(tmp_path)
    f.wait_phase("HOVER")
    kids = _children(f.proc.pid)
    assert kids and f.radio_folders()
    f.proc.send_signal(sig)
    out = f.finish()
    assert f.proc.returncode == 128 + sig, (f.proc.returncode, "".join(f.err)[-2000:])
    assert "interrupted: True" in out and "touched_down: False" in out
    assert not any(_alive(k) for k in kids)
    assert f.radio_folders() == []


def test_the_emulator_dies_with_a_killed_ground_station(tmp_path):
    f = _Flight(tmp_path)
    f.wait_phase("TAKEOFF")
    kids = _children(f.proc.pid)
    assert kids
    f.proc.kill()
    f.finish(10)
    deadline = time.monotonic() + 15
    while any(_alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(k) for k in kids)
    assert f.radio_folders() == []          # it was told SIGTERM, and cleaned up


def test_a_built_in_scenario_by_name_and_a_wrong_name():
    r = subprocess.run([sys.executable, "-m", "groundstation", "sitl", "--scenario", "land_nowhere"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "land_nowhere" in r.stderr and "land_sine" in r.stderr     # says what exists
