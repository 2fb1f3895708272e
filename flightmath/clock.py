"""Clocks that decide whether a loop runs in real time or in lockstep.

A loop asks ``clock.wait_tick()`` once per period.  The math never reads the
wall clock; only these objects do.

* :class:`RealTimeClock` sleeps to absolute deadlines ``t0 + k period``, so
  rounding in one sleep never accumulates into drift.  A tick that starts
  after its deadline plus a tolerance counts as an overrun; the loop then
  re-anchors its deadlines at the late instant instead of running ticks back
  to back to catch up, as a real flight controller would.
* :class:`LockstepClock` advances simulated time by one period per tick and
  never sleeps: the run is as fast as the computer and repeatable bit for bit.
"""
from __future__ import annotations

import time


class LockstepClock:
    def __init__(self, period_s: float):
        self.period_s = period_s
        self.tick = 0
        self.overruns = 0

    def now_s(self) -> float:
        return self.tick * self.period_s

    def restart(self) -> None:
        pass

    def wait_tick(self) -> None:
        self.tick += 1


class RealTimeClock:
    def __init__(self, period_s: float, tolerance_s: float | None = None,
                 monotonic=time.monotonic, sleep=time.sleep):
        self.period_s = period_s
        self.tolerance_s = period_s * 0.5 if tolerance_s is None else tolerance_s
        self._monotonic, self._sleep = monotonic, sleep
        self.t0 = monotonic()
        self.tick = 0
        self.overruns = 0

    def now_s(self) -> float:
        return self.tick * self.period_s

    def restart(self) -> None:
        """Anchor the deadlines at this instant (after slow set-up work)."""
        self.t0 = self._monotonic() - self.tick * self.period_s

    def wait_tick(self) -> None:
        self.tick += 1
        deadline = self.t0 + self.tick * self.period_s
        late = self._monotonic() - deadline
        if late > self.tolerance_s:
            self.overruns += 1
            # Re-anchor: the missed time is gone; keep the period from here on.
            self.t0 += late
            return
        if late < 0:
            self._sleep(-late)
