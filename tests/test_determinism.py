"""A seed is one run: lockstep owes nothing to the wall clock (issue 10).

The README's own command, ``groundstation sitl --lockstep --json``, flown in
several ways for each of two scenarios, must print the same summary but for the
wall-clock fields (``groundstation.sitl.WALL_CLOCK_FIELDS``):

* warm -- the JIT cache as the rest of the suite left it;
* cold -- a fresh, empty numba cache for both processes (each compiles all of
  its kernels: ~30 s on this machine), which used to change the run;
* stalled -- random pauses of up to 0.25 s injected into both processes'
  loops (``FLOWLAND_TEST_STALL``), far longer than any frame's work.

All of them fly at once, beside a busy-loop process eating a core: every flight
is loaded, by the loop and by the others, each differently.  (A flight at the
lowest priority was tried as a fourth history: beside a CI machine's own busy
process it gets almost no CPU at all and the test takes many minutes.)  Each variant is a different
wall-clock history; lockstep hands every byte and frame over by count, so none
of it may show in the flight.  The cold flight, which compiles every kernel of
both processes (the dearest variant by far), flies one scenario: what a compile
does to the wall clock does not depend on the deck under the vehicle.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import pytest

from groundstation.sitl import WALL_CLOCK_FIELDS

pytestmark = pytest.mark.slow

CASES = [("land_sine", 0), ("land_sum_of_sines", 3)]
COLD_CASE = "land_sum_of_sines"


def _fly(scenario: str, seed: int, env: dict, cwd) -> dict:
    cmd = [sys.executable, "-m", "groundstation", "sitl", "--lockstep", "--json",
           "--scenario", scenario, "--seed", str(seed)]
    r = subprocess.run(cmd, env={**os.environ, **env}, cwd=cwd, capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def _comparable(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in WALL_CLOCK_FIELDS}


VARIANTS = {
    "warm": lambda tmp: {},
    "cold": lambda tmp: {"NUMBA_CACHE_DIR": str(tmp / "empty-jit-cache")},
    "stalled": lambda tmp: {"FLOWLAND_TEST_STALL": "p=0.01,max_s=0.25,seed=5"},
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Every (scenario, variant) flight, all side by side beside a busy loop."""
    jobs = []
    for scenario, seed in CASES:
        for name, env in VARIANTS.items():
            if name == "cold" and scenario != COLD_CASE:
                continue
            tmp = tmp_path_factory.mktemp(f"{scenario}-{name}")
            jobs.append(((scenario, name), scenario, seed, env(tmp), tmp))
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        with ThreadPoolExecutor(len(jobs)) as pool:
            futures = {key: pool.submit(_fly, sc, seed, env, tmp) for key, sc, seed, env, tmp in jobs}
            return {key: f.result() for key, f in futures.items()}
    finally:
        hog.kill()
        hog.wait()


@pytest.mark.parametrize("scenario,seed", CASES)
def test_every_wall_clock_history_flies_one_run(runs, scenario, seed):
    mine = {variant: summary for (sc, variant), summary in runs.items() if sc == scenario}
    assert set(mine) == {"warm", "stalled"} | ({"cold"} if scenario == COLD_CASE else set())
    if "cold" in mine:
        assert mine["cold"]["jit_compiles_after_ready"] == {"emulator": 0, "groundstation": 0}
    reference = _comparable(mine["warm"])
    assert reference["touched_down"], reference
    for name, summary in mine.items():
        assert _comparable(summary) == reference, (name, summary, reference)
