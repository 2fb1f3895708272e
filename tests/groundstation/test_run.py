"""``groundstation run`` against the emulator in its own process, as it would fly hardware.

The emulator (``firmware_sim.cli``, real time) is only reached through its
radio pseudo-terminal and its video port; ``groundstation run`` is a second
process with a piped stdin, so the operator's commands go in the way a
script would send them.  One full land mission (~30 s), one hover mission
the operator aborts (~15 s); the rest are the checks that must fail fast,
before anything flies, and the pieces run() is made of.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from groundstation import run as gs_run
from groundstation.cli import main as cli_main
from groundstation.config import DEFAULT_CONFIG, load_groundstation_config
from groundstation.control.flow_control import FlowGains
from groundstation.mission import MissionParams
from groundstation.operator import KeyboardOperator
from groundstation.sitl import Emulator

pytestmark = pytest.mark.slow   # real-time missions against the emulator process

ROOT = Path(__file__).resolve().parents[2]


# -- the emulator and the ground station as processes ----------------------------------------
@pytest.fixture
def emulator():
    """``(link path, video HOST:PORT)`` of a real-time ``firmware-sim``; stopped afterwards."""
    emu = Emulator([sys.executable, "-m", "firmware_sim.cli", "--video", "0",
                    "--video-latency-ms", "40"])
    try:
        ports = emu.wait_ready()
        yield ports["link-stable"], ports["video"]
    finally:
        emu.stop()


@pytest.fixture
def short_hover(tmp_path):
    path = tmp_path / "gs.toml"
    path.write_text("[mission]\nhover_s = 2.0\n")
    return path


def _start_run(link: str, video: str, config: Path, mission: str, *extra) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "groundstation", "run", "--connect", f"{link},57600",
           "--video", f"sitl:{video}", "--mission", mission, "--json", "--config", str(config),
           "--max-time", "70", *extra]
    return subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT)


class _StderrWatch:
    """Collects a process's stderr lines on a thread; ``wait_for(text)`` until one has it."""

    def __init__(self, proc: subprocess.Popen):
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(proc.stderr,), daemon=True)
        self._thread.start()

    def _read(self, stream):
        for line in stream:
            with self._cond:
                self.lines.append(line)
                self._cond.notify_all()

    def wait_for(self, text: str, timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: any(text in ln for ln in self.lines), timeout_s)

    def text(self) -> str:
        self._thread.join(5)
        return "".join(self.lines)


def _finish(proc: subprocess.Popen, watch: _StderrWatch, timeout_s: float):
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        pytest.fail("groundstation run did not finish:\n" + watch.text()[-3000:])
    out = proc.stdout.read()
    return proc.returncode, out, watch.text()


def _phases(summary: dict) -> list[str]:
    return [p.split()[1] for p in summary["phases"]]


def test_land_mission_end_to_end(emulator, short_hover):
    link, video = emulator
    proc = _start_run(link, video, short_hover, "land")
    watch = _StderrWatch(proc)
    code, out, err = _finish(proc, watch, timeout_s=90)
    assert code == 0, err[-3000:]
    summary = json.loads(out.strip().splitlines()[-1])
    phases = _phases(summary)
    assert phases[-2:] == ["TOUCHDOWN", "DONE"], summary["phases"]
    assert "HOVER" in phases and "LAND" in phases and "ABORT" not in phases
    assert summary["frames"] > 200 and summary["flow_valid_fraction"] > 0.8
    assert summary["link"]["received"] > 0 and "loss" in summary["link"]["summary"]
    assert any("DONE" in line for line in summary["mission_log"])
    assert "phase TOUCHDOWN" in err        # the operator sees each phase change


def test_hover_mission_operator_abort(emulator, short_hover):
    """A hover mission hovers until told; "a" on stdin: the vehicle's LAND mode, down, DONE, 1."""
    link, video = emulator
    proc = _start_run(link, video, short_hover, "hover")
    watch = _StderrWatch(proc)
    try:
        assert watch.wait_for("phase HOVER", timeout_s=40), watch.text()[-3000:]
        proc.stdin.write("a\n")
        proc.stdin.flush()
        code, out, err = _finish(proc, watch, timeout_s=45)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 1, err[-3000:]
    summary = json.loads(out.strip().splitlines()[-1])
    phases = _phases(summary)
    assert phases[-2:] == ["ABORT", "DONE"], summary["phases"]
    assert "TOUCHDOWN" not in phases
    assert any("operator abort" in line for line in summary["mission_log"])
    assert "operator: abort" in err


# -- errors: before anything flies -----------------------------------------------------------
def test_missing_device_fails_fast_naming_it():
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "groundstation", "run", "--connect",
                        "/dev/ttyNOPE_gs,57600", "--video", "sitl:127.0.0.1:9"],
                       stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=30,
                       cwd=ROOT)
    assert r.returncode == 2
    assert "/dev/ttyNOPE_gs" in r.stderr and r.stdout == ""
    assert time.monotonic() - t0 < 15


def _run_cli(*argv) -> int:
    return cli_main(["run", *argv])


def test_missing_video_is_named_before_connecting(capsys, tmp_path):
    code = _run_cli("--connect", "/dev/ttyNOPE_gs", "--video", str(tmp_path / "nope.avi"))
    err = capsys.readouterr().err
    assert code == 2
    assert "nope.avi" in err and "ttyNOPE" not in err      # the device was never tried


def test_bad_rerun_spec_fails_before_connecting(capsys):
    code = _run_cli("--connect", "/dev/ttyNOPE_gs", "--video", "0", "--rerun", "sav:x.rrd")
    err = capsys.readouterr().err
    assert code == 2
    assert "--rerun" in err and "ttyNOPE" not in err


def test_bad_config_key_names_file_and_key(capsys, tmp_path):
    cfg = tmp_path / "gs.toml"
    cfg.write_text("[mission]\nhover_s = 2.0\n\n[gains]\nkp = [1, 1, 1]\n")
    code = _run_cli("--connect", "/dev/ttyNOPE_gs", "--video", "0", "--config", str(cfg))
    err = capsys.readouterr().err
    assert code == 2
    assert str(cfg) in err and "gains.kp" in err and "ttyNOPE" not in err


def test_no_heartbeat_names_the_port_and_leaves_no_tlog(capsys, tmp_path):
    """A port with nothing on it (a pseudo-terminal nobody writes to)."""
    master, slave = os.openpty()
    try:
        port = os.ttyname(slave)
        tlog = tmp_path / "flight.tlog"
        t0 = time.monotonic()
        code = _run_cli("--connect", port, "--video", "0", "--timeout", "0.5", "--tlog", str(tlog))
        err = capsys.readouterr().err
    finally:
        os.close(master)
        os.close(slave)
    assert code == 2
    assert "no heartbeat" in err and port in err
    assert time.monotonic() - t0 < 5
    assert not tlog.exists()


# -- the pieces ------------------------------------------------------------------------------
def _real_loop():
    """A real FlightLoop with nothing attached: ``request`` needs no link, and what it
    queued is what the loop's next perceive step hands the mission."""
    import flowland_configs
    from flightmath.params import load
    from flightmath.vehicle import Vehicle
    from groundstation.control.flow_control import FlowGains
    from groundstation.flight import FlightLoop
    from groundstation.mission import MissionParams
    vehicle = load(flowland_configs.path("vehicle.toml"), Vehicle)
    return FlightLoop(None, None, None, vehicle, FlowGains(), MissionParams())


def _queued(loop) -> list[str]:
    """Everything the operator queued so far, in order (taken off the queue)."""
    q, out = loop.perceiver.operator, []
    while not q.empty():
        out.append(q.get_nowait())
    return out


def _wait(predicate, timeout_s: float = 3.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def test_keyboard_operator_reads_lines_from_a_pipe():
    loop, (r, w) = _real_loop(), os.pipe()
    out = _Lines()
    with open(r, "r") as stream:
        keys = KeyboardOperator(loop, stream=stream, out=out, poll_s=0.02)
        assert not keys.is_tty
        with keys:
            os.write(w, b"hold\nx\n")
            assert _wait(lambda: any("'x' is not a command" in ln for ln in out.lines))
            os.write(w, b"a\n")
            assert _wait(lambda: loop.perceiver.operator.qsize() == 2)
            os.close(w)
        assert not keys._thread.is_alive()
    assert _queued(loop) == ["hold", "abort"]
    assert keys.history == ["hold", "abort"] and not keys.quit.is_set()
    assert "hold, land, abort, disarm" in out.lines[0]          # the help comes first


def test_keyboard_quit_aborts_and_asks_to_end():
    loop = _real_loop()
    keys = KeyboardOperator(loop, stream=_NoFd(), out=_Lines())
    assert keys.handle("q") == "abort" and keys.quit.is_set()
    assert keys.handle("  D ") == "disarm" and keys.handle("") is None
    assert _queued(loop) == ["abort", "disarm"]


class _Lines:
    def __init__(self):
        self.lines: list[str] = []

    def write(self, text):
        self.lines.extend(t for t in text.splitlines() if t)

    def flush(self):
        pass


class _NoFd:
    def readline(self):
        return ""


def test_default_config_is_the_schema_defaults():
    mission, gains = load_groundstation_config(DEFAULT_CONFIG)
    assert mission == MissionParams() and gains == FlowGains()
    gains_toml = gs_run.load(ROOT / "configs" / "gains.toml", FlowGains)
    assert gains == gains_toml


def test_exit_codes():
    def flight(names, stop=None, stop_at=None, error=None):
        f = gs_run.Flight(phases=[(float(i), n) for i, n in enumerate(names)], error=error)
        if stop:
            f.stop, f.stop_index = stop, len(names) if stop_at is None else stop_at
        return f
    landed = ["ARM", "TAKEOFF", "HOVER", "LAND", "TOUCHDOWN", "DONE"]
    assert gs_run.exit_code("land", flight(landed)) == 0
    assert gs_run.exit_code("land", flight(landed[:4], stop="max-time")) == 1
    assert gs_run.exit_code("land", flight(landed, error="boom")) == 2
    hovered = ["ARM", "TAKEOFF", "HOVER", "ABORT", "DONE"]
    assert gs_run.exit_code("hover", flight(hovered, stop="quit", stop_at=3)) == 0
    assert gs_run.exit_code("hover", flight(hovered)) == 1                   # operator "a"
    assert gs_run.exit_code("hover", flight(hovered, stop="quit", stop_at=5)) == 1  # aborted first
    assert gs_run.exit_code("hover", flight(["ARM", "TAKEOFF"], stop="ctrl-c")) == 1


def test_keyboard_operator_on_a_terminal_takes_single_keys_and_restores_it():
    """cbreak: a key acts without Enter; the terminal's settings come back, on an exception too."""
    import termios
    master, slave = os.openpty()
    try:
        before = termios.tcgetattr(slave)
        loop, out = _real_loop(), _Lines()
        with open(slave, "r", closefd=False) as stream:
            with pytest.raises(RuntimeError):
                with KeyboardOperator(loop, stream=stream, out=out, poll_s=0.02) as keys:
                    assert keys.is_tty
                    assert not termios.tcgetattr(slave)[3] & termios.ICANON   # cbreak
                    os.write(master, b"hz")
                    assert _wait(lambda: any("'z' is not a command" in ln for ln in out.lines))
                    raise RuntimeError("the flight loop failed")
        assert termios.tcgetattr(slave) == before
        assert _queued(loop) == ["hold"]
        assert "keys: h hold" in out.lines[0]
    finally:
        os.close(master)
        os.close(slave)
