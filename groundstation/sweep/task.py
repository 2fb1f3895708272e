"""One mission of a sweep: the real two-process lockstep flight, as a row.

:func:`run_task` is what a Dask worker runs.  It writes the mission's files
(:func:`groundstation.sweep.apply.plan`) into a temporary folder of its own
(``flowland-sweep-<id>-*``; workers need no shared file system), checks them with
their schemas, and flies them in a child process::

    python -m groundstation.sweep.task FOLDER      # = groundstation sweep --replay FOLDER

which calls :func:`groundstation.sitl.run` (the emulator is its child in turn:
``firmware-sim --config-dir FOLDER/config --lockstep ...``, the ground station on
its nominal vehicle model) and prints one JSON summary line.  The child is its
own process group: past the mission's ``timeout_s`` the whole group (ground
station and emulator) is stopped, SIGTERM then SIGKILL.  Whatever goes wrong
(a config the schema refuses, an emulator killed mid-flight, a crash, a
timeout) the row says ``status = "failed"`` and why; nothing is raised.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

# The summary's fields a row keeps as they are (groundstation sitl --json), in order.
SUMMARY_FIELDS = ("touched_down", "on_deck", "end_offset_m", "touchdown_rel_speed_m_s", "bounce_m", "descent_max_rise_m",
                  "hover_drift_m", "height_rmse_m", "max_tilt_deg", "sim_time_s", "wall_time_s",
                  "deadline_misses", "interrupted", "ticks", "latency_sim_ms", "latency_wall_ms",
                  "truth_rows_lost")
FLOAT_FIELDS = {"end_offset_m", "touchdown_rel_speed_m_s", "bounce_m", "descent_max_rise_m", "hover_drift_m",
                "height_rmse_m", "max_tilt_deg", "sim_time_s", "wall_time_s", "latency_sim_ms",
                "latency_wall_ms"}
INT_FIELDS = {"deadline_misses", "ticks", "truth_rows_lost", "jit_compiles_emulator",
              "jit_compiles_groundstation", "emulator_frames"}
KILL_GRACE_S = 10.0


def replay_command(folder: str | Path) -> str:
    return f"groundstation sweep --replay {folder}"


def sitl_command(folder: str | Path, mission: dict) -> str:
    """The `groundstation sitl` command of the mission's world and scene (its deck motion,
    start pose, camera): `groundstation sitl` has no flag for the emulator's --config-dir or
    radio, so the perturbed vehicle, sensors, radio and video latency are nominal there."""
    gains = f" --gains {Path(folder) / 'gains.toml'}" if mission.get("gains") else ""
    return (f"groundstation sitl --scenario {Path(folder) / 'scenario'} --seed {mission['seed']} "
            f"--lockstep --json --max-time {mission['max_time_s']:g}{gains}")


# -- the child: one flight ---------------------------------------------------------

class _Emulators:
    """The emulator processes :func:`groundstation.sitl.run` starts in this process (its
    ``Emulator`` class wrapped while a mission flies), for their exit status afterwards:
    a flight that ends in an exception says whether the emulator died first."""

    def __init__(self):
        self.started = []

    def __enter__(self):
        from groundstation import sitl
        self._original = original = sitl.Emulator
        started = self.started

        class Recorded(original):
            def __init__(self, *a, **k):
                super().__init__(*a, **k)
                started.append(self)
        sitl.Emulator = Recorded
        return self

    def __exit__(self, *exc):
        from groundstation import sitl
        sitl.Emulator = self._original
        return False

    def returncode(self):
        for em in self.started:
            try:
                return em.proc.wait(1.0)
            except Exception:        # noqa: BLE001 -- still running or never started
                return None
        return None


def emulator_death(code) -> str:
    """What the emulator's exit status says ('' when it exited normally)."""
    if code is None or code == 0:
        return ""
    if code < 0:
        name = signal.Signals(-code).name if -code in signal.Signals._value2member_map_ else str(-code)
        return f"the emulator (firmware-sim) was killed by {name} mid-flight"
    return f"the emulator (firmware-sim) exited with status {code} mid-flight"


def fly(folder: Path) -> dict:
    """Fly the mission in ``folder`` (mission.json, config/, scenario/): the summary, as
    ``groundstation sitl --json`` prints it, plus what the emulator said of itself.  An
    exception out of the flight is raised again with ``emulator_returncode`` set on it."""
    from groundstation import sitl
    from .apply import emulator_args
    folder = Path(folder).resolve()
    mission = json.loads((folder / "mission.json").read_text())
    gains = None
    if mission.get("gains"):
        from flightmath.params import from_dict
        from groundstation.control.flow_control import FlowGains
        gains = from_dict(mission["gains"], FlowGains, source=str(folder / "mission.json"),
                          prefix="gains.")
    with _Emulators() as emulators:
        try:
            summary = sitl.run(folder / "scenario", seed=mission["seed"], gains=gains,
                               max_time_s=mission["max_time_s"], lockstep=True,
                               video_latency_ms=mission["video_latency_ms"],
                               extra_emulator_args=emulator_args(folder, mission))
        except Exception as exc:
            exc.emulator_returncode = emulators.returncode()
            raise
    emu = summary.get("emulator") or {}
    out = {k: v for k, v in summary.items() if k not in ("mission_log", "flow_rows", "truth", "emulator")}
    out["emulator_summary"] = {k: v for k, v in emu.items() if not isinstance(v, (dict, list))}
    out["emulator_returncode"] = emulators.returncode()
    return out


def child_main(argv=None) -> int:
    import argparse
    p = argparse.ArgumentParser(prog="python -m groundstation.sweep.task",
                                description="fly one sweep mission's folder (lockstep), print its "
                                            "summary as one JSON line")
    p.add_argument("folder", type=Path)
    args = p.parse_args(argv)

    def on_signal(_signum, _frame):
        raise KeyboardInterrupt
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, on_signal)
    from .apply import check
    try:
        check(args.folder)
    except (ValueError, OSError) as exc:
        print(f"sweep mission: {exc}", file=sys.stderr)
        return 2
    _test_hook(args.folder)
    try:
        summary = fly(args.folder)
    except Exception as exc:         # noqa: BLE001 -- said as one JSON line, then the traceback
        traceback.print_exc()
        print(json.dumps({"error": f"{type(exc).__name__}: {exc}",
                          "emulator_returncode": getattr(exc, "emulator_returncode", None)}), flush=True)
        return 1
    print(json.dumps(summary, default=str), flush=True)
    return 0


def _test_hook(folder: Path) -> None:
    """FLOWLAND_SWEEP_TEST_CRASH=<mission id>: that mission's child raises before flying
    (tests: an exception in a mission is a failed row)."""
    target = os.environ.get("FLOWLAND_SWEEP_TEST_CRASH")
    if target and json.loads((Path(folder) / "mission.json").read_text())["id"] == target:
        raise RuntimeError("FLOWLAND_SWEEP_TEST_CRASH: this mission was told to crash")


# -- the worker: one task ----------------------------------------------------------

def row_of(mission: dict, summary: dict | None, status: str, reason: str, task_wall_s: float) -> dict:
    """The mission's Parquet row: identity, inputs drawn (``in_*``), every summary field."""
    row = {"mission_id": mission["id"], "sweep": mission["sweep"], "sweep_digest": mission["sweep_digest"],
           "scenario": mission["scenario"], "seed": int(mission["seed"]), "status": status,
           "reason": reason, "success": None, "mission_kind": mission.get("kind"),
           "task_wall_s": round(task_wall_s, 2), "worker_host": socket.gethostname()}
    for k, v in mission["draws"].items():
        row["in_" + k.replace(".", "_").replace("[", "_").replace("]", "")] = v
    row["in_video_latency_ms"] = float(mission["video_latency_ms"])
    s = summary or {}
    for k in SUMMARY_FIELDS:
        v = s.get(k)
        if v is not None and k in FLOAT_FIELDS:
            v = float(v)
        elif v is not None and k in INT_FIELDS:
            v = int(v)
        row[k] = v
    jit = s.get("jit_compiles_after_ready") or {}
    row["jit_compiles_emulator"] = jit.get("emulator")
    row["jit_compiles_groundstation"] = jit.get("groundstation")
    emu = s.get("emulator_summary") or {}
    row["emulator_frames"] = emu.get("frames")
    row["emulator_stopped_by"] = emu.get("stopped_by")
    row["phases"] = json.dumps(s.get("phases")) if s.get("phases") is not None else None
    row["last_phase"] = s["phases"][-1].split()[-1] if s.get("phases") else None
    if status == "ok":
        if mission.get("kind") == "hover":
            row["success"] = row["hover_drift_m"] is not None
        else:
            # Touched down with the gear on the deck (not on the floor beside it).
            row["success"] = bool(row["touched_down"]) and row.get("on_deck") is not False
    else:
        row["success"] = False
    return row


def _failure_in(summary: dict) -> str:
    """Why a summary that came back is not a whole mission ('' when it is)."""
    if not summary.get("emulator_summary"):
        died = emulator_death(summary.get("emulator_returncode"))
        return (f"{died}: it wrote no summary" if died else
                "the emulator (firmware-sim) exited without its summary (killed or crashed mid-flight)")
    if summary.get("interrupted"):
        return "the flight was interrupted (a signal)"
    return ""


def _stop_group(proc: subprocess.Popen) -> None:
    for sig, wait in ((signal.SIGTERM, KILL_GRACE_S), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(wait)
            return
        except subprocess.TimeoutExpired:
            continue


def _pdeathsig():
    """A preexec function: SIGTERM when the parent dies (Linux PR_SET_PDEATHSIG), libc loaded
    here, in the parent, so the forked child only calls it."""
    try:
        import ctypes
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
    except (OSError, AttributeError):
        return None
    return lambda: libc.prctl(1, signal.SIGTERM)


def run_task(plan: dict, keep_folder: bool = False) -> dict:
    """Fly one planned mission (:func:`groundstation.sweep.apply.plan`) and return its row.
    Never raises for the mission's sake: a failure is a row with the reason."""
    from .apply import check
    mission = plan["mission"]
    start = time.monotonic()
    folder = Path(tempfile.mkdtemp(prefix=f"flowland-sweep-{mission['id']}-"))
    try:
        for rel, text in plan["files"].items():
            (folder / rel).parent.mkdir(parents=True, exist_ok=True)
            (folder / rel).write_text(text)
        try:
            check(folder)
        except (ValueError, OSError) as exc:
            return row_of(mission, None, "failed", f"perturbed config refused: {exc}",
                          time.monotonic() - start)
        cmd = [sys.executable, "-m", "groundstation.sweep.task", str(folder)]
        # Its own process group (a timeout stops the ground station and the emulator
        # together), and told to die with the worker (a worker closed or killed leaves
        # no mission running; the emulator dies with the mission's process in turn).
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True, preexec_fn=_pdeathsig())
        try:
            out, err = proc.communicate(timeout=mission["timeout_s"])
        except subprocess.TimeoutExpired:
            _stop_group(proc)
            out, err = proc.communicate()
            return row_of(mission, _last_json(out), "failed",
                          f"timeout: no result within {mission['timeout_s']:g} s (wall); stopped",
                          time.monotonic() - start)
        summary = _last_json(out)
        if summary is not None and "error" in summary:
            lines = err.strip().splitlines()
            died = emulator_death(summary.get("emulator_returncode"))
            reason = (f"{died}: {summary['error']}" if died else f"the flight raised {summary['error']}")
            return row_of(mission, None, "failed", reason + "\n" + "\n".join(lines[-12:])[:4000],
                          time.monotonic() - start)
        if proc.returncode != 0 or summary is None:
            lines = err.strip().splitlines()
            how = (f"killed by signal {-proc.returncode}" if proc.returncode < 0
                   else f"exit status {proc.returncode}")
            last = lines[-1] if lines else "(nothing on stderr)"      # the exception, usually
            return row_of(mission, summary, "failed",
                          f"mission process {how}: {last}\n" + "\n".join(lines[-12:])[:4000],
                          time.monotonic() - start)
        reason = _failure_in(summary)
        return row_of(mission, summary, "failed" if reason else "ok", reason, time.monotonic() - start)
    except Exception as exc:             # noqa: BLE001 -- a row, never a lost sweep
        return row_of(mission, None, "failed",
                      f"{type(exc).__name__}: {exc}\n{traceback.format_exc()[-2000:]}",
                      time.monotonic() - start)
    finally:
        if not keep_folder:
            shutil.rmtree(folder, ignore_errors=True)


def _last_json(out: str | None) -> dict | None:
    for line in reversed((out or "").strip().splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                return None
    return None


if __name__ == "__main__":
    sys.exit(child_main())
