"""Sweep throughput: missions per hour on a LocalCluster of 1 worker and of N workers.

The same sweep (``--missions`` lockstep missions: land_sine, seeds 0.., no perturbation,
so every run flies the same work) is flown by ``groundstation.sweep.run_sweep`` on a
1-worker LocalCluster and on an N-worker one (default: every core), into throw-away
folders.  Reported: missions/hour for each, and ``scaling`` = rate(N) / rate(1), the
reference measured in the same run (ideal: N; each mission is itself two processes,
so on 2 cores 2 workers share the cores with their emulators).

    python benchmarks/bench_sweep_throughput.py [--missions 8] [--workers 2]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from groundstation.sweep.run import run_sweep  # noqa: E402

SWEEP = """name = "throughput"
scenarios = ["land_sine"]
seeds = {{start = 0, count = {n}}}
max_time_s = 45.0
timeout_s = 600.0
"""


def _rate(n_missions: int, workers: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="flowland-throughput-") as tmp:
        f = Path(tmp) / "sweep.toml"
        f.write_text(SWEEP.format(n=n_missions))
        r = run_sweep(f, Path(tmp) / "out", workers=workers, progress=False, report=False)
        if r.failed or r.ok != n_missions:
            raise SystemExit(f"{workers} worker(s): {r.failed} of {n_missions} missions failed")
        return {"workers": workers, "wall_s": round(r.wall_s, 1),
                "missions_per_hour": round(r.missions_per_hour, 1)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--missions", type=int, default=8)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 2)
    args = ap.parse_args()
    one = _rate(args.missions, 1)
    many = _rate(args.missions, args.workers)
    print(json.dumps(one))
    print(json.dumps(many))
    print(json.dumps({"missions": args.missions, "cores": os.cpu_count(),
                      "missions_per_hour_1_worker": one["missions_per_hour"],
                      f"missions_per_hour_{args.workers}_workers": many["missions_per_hour"],
                      "scaling": round(many["missions_per_hour"] / one["missions_per_hour"], 2)}))


if __name__ == "__main__":
    main()
