"""When a slow sensor (magnetometer, sonar) takes its next reading.

Times are kept in whole microseconds so a 20 ms period stays exactly 20 ms
over hours of simulated time (float seconds would drift by rounding).
"""
from __future__ import annotations

import numpy as np


class PeriodicSchedule:
    """Fires at the first truth row at or after each multiple of ``period_us``.

    The first reading is taken at the first row ever seen.  If the caller
    skips ahead by more than a period, the schedule restarts from the row it
    fired on instead of firing a burst of stale readings.
    """

    def __init__(self, period_s: float):
        self.period_us = int(round(period_s * 1e6))
        if self.period_us <= 0:
            raise ValueError(f"period must be at least 1 us, got {period_s!r} s")
        self._next_us: int | None = None

    def due_row(self, t_s: np.ndarray) -> int:
        """Index of the row of ``t_s`` that takes a reading, or -1 for none."""
        if self._next_us is None:
            self._next_us = int(round(float(t_s[0]) * 1e6))
        threshold_s = (self._next_us - 0.5) * 1e-6  # half a us: immune to float rounding
        if float(t_s[-1]) < threshold_s:
            return -1
        row = int(np.searchsorted(t_s, threshold_s))
        row_us = int(round(float(t_s[row]) * 1e6))
        self._next_us += self.period_us
        if self._next_us <= row_us:
            self._next_us = row_us + self.period_us
        return row
