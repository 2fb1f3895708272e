"""Time to first heartbeat: how long a person waits between starting ``firmware-sim`` and a link.

``firmware-sim --video 0`` is started as a process (as ``groundstation sitl``
does); measured, in wall seconds from the process start:

* ``ready_s``: until it prints ``ready:`` (its ports are open and every kernel
  it flies with is compiled or loaded from the cache);
* ``first_heartbeat_s``: until a HEARTBEAT is read on the link it announced;
* ``after_ready_s``: the difference -- what a ground station that connects on
  ``ready`` waits (the heartbeat is 1 Hz, so up to ~1 s by design).

Cold: a fresh, empty numba cache (``NUMBA_CACHE_DIR``), as on a new clone.
Warm: the cache the cold runs left.  The reference in the same run is the
bare interpreter start with the project's imports (``import_s``), the floor
nothing can beat; ``warm_vs_import`` is the ratio.

    python benchmarks/bench_first_heartbeat.py [--cold 1] [--warm 3]
"""
from __future__ import annotations

import argparse
import json
import os
import select
import statistics
import subprocess
import sys
import tempfile
import time

from flightmath.mavlink_codec import make_codec


def _once(env: dict) -> dict:
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "firmware_sim.cli", "--video", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env={**os.environ, **env})
    try:
        ports = {}
        while "ready" not in ports:
            line = proc.stdout.readline()
            if not line:
                raise RuntimeError("firmware-sim exited before it was ready")
            name, _, value = line.partition(":")
            ports[name] = value.strip()
        t_ready = time.monotonic() - t0
        fd = os.open(ports["link"], os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        codec = make_codec(255, 190)
        try:
            while True:
                if select.select([fd], [], [], 5.0)[0]:
                    msgs = codec.parse_buffer(os.read(fd, 4096)) or []
                    if any(m.get_type() == "HEARTBEAT" for m in msgs):
                        break
                elif time.monotonic() - t0 > 120:
                    raise RuntimeError("no heartbeat")
        finally:
            os.close(fd)
        t_hb = time.monotonic() - t0
    finally:
        proc.terminate()
        proc.wait(10)
    return {"ready_s": t_ready, "first_heartbeat_s": t_hb, "after_ready_s": t_hb - t_ready}


def _import_time() -> float:
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-c", "import firmware_sim.emulator, firmware_sim.world.camera"],
                   check=True)
    return time.monotonic() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cold", type=int, default=1)
    ap.add_argument("--warm", type=int, default=3)
    args = ap.parse_args()
    cache = tempfile.mkdtemp(prefix="flowland-cold-jit-")
    cold = []
    for k in range(args.cold):
        fresh = tempfile.mkdtemp(prefix="flowland-cold-jit-")
        cold.append(_once({"NUMBA_CACHE_DIR": fresh}))
        print(f"cold {k}: {cold[-1]}", file=sys.stderr)
        cache = fresh
    warm = []
    for k in range(args.warm):
        warm.append(_once({"NUMBA_CACHE_DIR": cache}))
        print(f"warm {k}: {warm[-1]}", file=sys.stderr)
    imports = [_import_time() for _ in range(3)]

    def agg(runs, key):
        return {"median": round(statistics.median(r[key] for r in runs), 2),
                "best": round(min(r[key] for r in runs), 2)}
    out = {"cold_ready_s": agg(cold, "ready_s"), "cold_first_heartbeat_s": agg(cold, "first_heartbeat_s"),
           "cold_after_ready_s": agg(cold, "after_ready_s"),
           "warm_ready_s": agg(warm, "ready_s"), "warm_first_heartbeat_s": agg(warm, "first_heartbeat_s"),
           "warm_after_ready_s": agg(warm, "after_ready_s"),
           "import_s_best": round(min(imports), 2)}
    out["warm_vs_import"] = round(out["warm_first_heartbeat_s"]["best"] / out["import_s_best"], 2)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
