"""PPM RC receiver: normalised stick positions to channel pulse widths (thesis 3.2.1).

Sticks are ``(roll, pitch, throttle, yaw, aux5, ...)``: roll, pitch, yaw and
the aux channels in ``[-1, 1]``, throttle in ``[0, 1]``.  Per channel, with
the transmitter's own end points from the config (real sticks are not exactly
1100/1500/1900):

    symmetric: s >= 0 -> centre + s (max - centre),  s < 0 -> centre + s (centre - min)
    throttle:  t      -> min + t (max - min)

then rounded to whole microseconds plus an integer jitter uniform in
``[-jitter_us, jitter_us]`` (the PPM decoder's timer resolution and the
transmitter's frame-to-frame wobble).  Out-of-range stick input is clamped
(the stick hits its mechanical stop); NaN is refused with ``ValueError``.
Channels not given read their minimum, i.e. a switch in its first position.
"""
from __future__ import annotations

import math

import numpy as np

from firmware_sim.hal import RC_CHANNELS, RcFrame

from .config import RcConfig

THROTTLE = 2  # channel 3, as ArduCopter maps it
JITTER_BLOCK_ROWS = 512
_NAMES = ("roll", "pitch", "throttle", "yaw") + tuple(f"aux{i}" for i in range(5, RC_CHANNELS + 1))


class RcReceiver:
    """What the APM's PPM decoder hands the firmware each frame."""

    def __init__(self, params: RcConfig, rng: np.random.Generator):
        self.params = params
        self._rng = rng
        self._min = np.asarray(params.min_us, dtype=float)
        self._centre = np.asarray(params.centre_us, dtype=float)
        self._max = np.asarray(params.max_us, dtype=float)
        self._lower = np.full(RC_CHANNELS, -1.0)
        self._lower[THROTTLE] = 0.0
        self._min_l, self._centre_l, self._max_l = (list(map(float, v)) for v in
                                                    (self._min, self._centre, self._max))
        self._lower_l = self._lower.tolist()
        self._jitter = np.zeros((0, RC_CHANNELS), dtype=np.int64)
        self._jitter_pos = 0

    def frame(self, t_us: int, sticks) -> RcFrame:
        s = np.asarray(sticks, dtype=float).ravel()
        if not 4 <= s.size <= RC_CHANNELS:
            raise ValueError(f"RC sticks: expected 4 to {RC_CHANNELS} values "
                             f"(roll, pitch, throttle, yaw, aux...), got {s.size}")
        if np.isnan(s).any():
            bad = ", ".join(_NAMES[i] for i in np.flatnonzero(np.isnan(s)))
            raise ValueError(f"RC sticks: NaN in {bad} (input {list(s)!r})")
        # Eight channels: plain floats are cheaper than numpy at this size.
        jitter = self._take_jitter()
        out = []
        for i in range(RC_CHANNELS):
            lo, mid, hi = self._min_l[i], self._centre_l[i], self._max_l[i]
            x = min(max(float(s[i]) if i < s.size else self._lower_l[i], self._lower_l[i]), 1.0)
            if i == THROTTLE:
                us = lo + x * (hi - lo)
            else:
                us = mid + x * (hi - mid) if x >= 0.0 else mid + x * (mid - lo)
            out.append(math.floor(us + 0.5) + int(jitter[i]))
        return RcFrame(int(t_us), tuple(out))

    def _take_jitter(self) -> np.ndarray:
        j = self.params.jitter_us
        if j == 0:
            return np.zeros(RC_CHANNELS, dtype=np.int64)
        if self._jitter_pos >= self._jitter.shape[0]:
            self._jitter = self._rng.integers(-j, j + 1, size=(JITTER_BLOCK_ROWS, RC_CHANNELS))
            self._jitter_pos = 0
        row = self._jitter[self._jitter_pos]
        self._jitter_pos += 1
        return row
