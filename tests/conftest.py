"""Shared fixtures: the emulator as its own process."""
import subprocess
import sys

import pytest


@pytest.fixture
def emulator():
    """``start(*args) -> (process, link path, stable link path)``: runs
    ``firmware-sim ARGS`` and waits for its ``link:`` line; stops it afterwards."""
    procs = []

    def start(*extra):
        proc = subprocess.Popen([sys.executable, "-m", "firmware_sim.cli", *extra],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = proc.stdout.readline()
        assert line.startswith("link: /dev/pts/"), line + proc.stderr.read()
        stable = proc.stdout.readline().split()[1]
        procs.append(proc)
        return proc, line.split()[1], stable
    yield start
    for p in procs:
        p.terminate()
        p.wait(5)
