"""Shared fixtures: the emulator as its own process."""
import sys

import pytest

from groundstation.sitl import Emulator


@pytest.fixture
def emulator():
    """``start(*args) -> (Emulator, link path, stable link path)``: runs
    ``firmware-sim ARGS`` as groundstation.sitl does (the same start-up: its
    stdout read on a thread, ``wait_ready`` for its ports and its compiled
    kernels); ``Emulator.ports`` holds every port it announced.  Stopped
    afterwards."""
    started = []

    def start(*extra):
        em = Emulator([sys.executable, "-m", "firmware_sim.cli", *extra])
        started.append(em)
        ports = em.wait_ready()
        return em, ports.get("link"), ports.get("link-stable")
    yield start
    for em in started:
        em.stop(5.0)
