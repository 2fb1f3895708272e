"""The whole two-process mission in lockstep: speed, loop latency, memory.

``groundstation sitl --lockstep`` on the default scenario (land_static): the
ground station runs in this process, ``firmware-sim`` in a child.  Reported:

* ``realtime_factor``: simulated seconds per wall second (best of the runs;
  the reference is real time itself, factor 1);
* ``latency_sim_ms`` / ``latency_wall_ms``: median time from a frame's
  exposure to the firmware applying the setpoint that answers it (measured
  on the vehicle side from the setpoint's timestamp), in simulated time --
  what the vehicle flies with -- and in wall time;
* ``peak_rss_mb_groundstation`` / ``peak_rss_mb_emulator``: peak resident
  memory of each process (``getrusage``; the issue's bound is 300 MB each);
* ``flight_realtime_factor``: the same without the start-up (both processes
  importing and loading their kernels), and ``timing_s``: where the best run's
  wall time went, by process and part (``groundstation sitl``'s summary field:
  the ground station waiting for frames, in the flow, in the rest; the
  emulator in world + firmware, camera, links, waiting for the ground station).

    python benchmarks/bench_mission.py [--runs 3] [--scenario DIR]
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from groundstation import sitl  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--scenario", default=str(ROOT / "configs" / "scenarios" / "land_static"))
    args = ap.parse_args()
    runs = []
    for k in range(args.runs):
        s = sitl.run(Path(args.scenario), seed=0, lockstep=True, max_time_s=120.0)
        runs.append(s)
        print(f"run {k}: sim {s['sim_time_s']} s in {s['wall_time_s']} s, touched down "
              f"{s['touched_down']}, latency {s.get('latency_sim_ms')} ms sim / "
              f"{s.get('latency_wall_ms')} ms wall", file=sys.stderr)
    factors = sorted(r["sim_time_s"] / r["wall_time_s"] for r in runs)
    best = max(runs, key=lambda r: r["sim_time_s"] / r["wall_time_s"])
    flight = sorted(r["sim_time_s"] / r["timing_s"]["flight"] for r in runs)
    kb = 1024.0   # Linux reports ru_maxrss in KiB
    out = {
        "scenario": Path(args.scenario).name,
        "runs": len(runs),
        "realtime_factor": round(factors[-1], 2),
        "realtime_factor_median": round(factors[len(factors) // 2], 2),
        "flight_realtime_factor": round(flight[-1], 2),
        "flight_realtime_factor_median": round(flight[len(flight) // 2], 2),
        "sim_time_s": best["sim_time_s"],
        "timing_s": best["timing_s"],
        "latency_sim_ms": runs[-1].get("latency_sim_ms"),
        "latency_wall_ms": min(r.get("latency_wall_ms") or 1e9 for r in runs),
        "peak_rss_mb_groundstation": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / kb, 1),
        "peak_rss_mb_emulator": round(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / kb, 1),
        "touched_down": all(r["touched_down"] for r in runs),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
