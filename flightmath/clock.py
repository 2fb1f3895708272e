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
        self.slept_s = 0.0      # never sleeps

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
        self.slept_s = 0.0      # how long the last wait_tick slept

    def now_s(self) -> float:
        return self.tick * self.period_s

    def restart(self) -> None:
        """Anchor the deadlines at this instant (after slow set-up work)."""
        self.t0 = self._monotonic() - self.tick * self.period_s

    def wait_tick(self) -> None:
        self.tick += 1
        deadline = self.t0 + self.tick * self.period_s
        late = self._monotonic() - deadline
        self.slept_s = 0.0
        if late > self.tolerance_s:
            self.overruns += 1
            # Re-anchor: the missed time is gone; keep the period from here on.
            self.t0 += late
            return
        if late < 0:
            self.slept_s = -late
            self._sleep(-late)


class StallInjector:
    """Test hook: random pauses in a loop, to prove lockstep owes nothing to the wall clock.

    ``FLOWLAND_TEST_STALL="p=0.02,max_s=0.3,seed=1"`` makes each call to
    :meth:`maybe_stall` sleep ``U(0, max_s)`` seconds with probability ``p``,
    drawn from its own seeded generator (so it cannot disturb any other).
    Unset (the default) it does nothing.
    """

    ENV = "FLOWLAND_TEST_STALL"

    def __init__(self, p: float = 0.0, max_s: float = 0.0, seed: int = 0, sleep=time.sleep):
        import random
        if not (0.0 <= p <= 1.0 and max_s >= 0.0):
            raise ValueError(f"{self.ENV}: p must be in [0, 1] and max_s >= 0 (got p={p}, max_s={max_s})")
        self.p, self.max_s, self._sleep = p, max_s, sleep
        self._rng = random.Random(seed)
        self.stalls = 0

    @classmethod
    def from_env(cls, salt: int = 0) -> "StallInjector":
        import os
        spec = os.environ.get(cls.ENV, "").strip()
        if not spec:
            return cls()
        try:
            kv = dict(item.split("=", 1) for item in spec.split(","))
            return cls(float(kv.get("p", 0.0)), float(kv.get("max_s", 0.0)),
                       int(kv.get("seed", 0)) + salt)
        except ValueError as exc:
            raise ValueError(f"{cls.ENV}={spec!r}: expected p=P,max_s=S[,seed=N] ({exc})") from None

    def maybe_stall(self) -> None:
        if self.p > 0.0 and self._rng.random() < self.p:
            self.stalls += 1
            self._sleep(self._rng.uniform(0.0, self.max_s))
