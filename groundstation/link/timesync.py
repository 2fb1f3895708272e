"""Vehicle boot time <-> host time, from MAVLink TIMESYNC exchanges.

The ground station sends ``TIMESYNC(tc1=0, ts1=t_send)`` with its own clock in
nanoseconds; the vehicle answers ``TIMESYNC(tc1=t_vehicle, ts1=t_send)`` with its
boot clock in nanoseconds, read when it handled the request.  Receiving the answer
at host time ``t_recv``:

    rtt    = t_recv - t_send                                    (1)
    offset = t_vehicle - (t_send + t_recv) / 2                  (2)

(2) is exact when the two one-way delays are equal; otherwise it is off by half
their difference, at most ``rtt / 2``.  Queueing on a serial link only ever adds
delay, so the samples with the smallest round trip are the ones whose two delays
are both close to the bare transmission time and the error bound ``rtt / 2`` is
tightest.  The estimate therefore uses only the ``best_fraction`` of the samples
in the window with the smallest RTT:

* the median of their offsets (a constant offset), or, once they span at least
  ``min_drift_span_s``, a least-squares line ``offset(t) = a + b (t - t_ref)``
  through them, which follows a vehicle crystal that runs fast or slow by ``b``
  (tens of ppm on an APM; over the default 64 s window at 2 Hz the slope is good
  to about 20 ppm with queueing jitter of a few ms).  A slope above ``max_drift``
  is not a crystal: the median is used instead.

Samples with a round trip above ``max_rtt_s`` are rejected outright, and a reply
is accepted only if its ``ts1`` is one this object issued (another ground station
on the same link gets answers too).  ``reset_after`` consecutive samples more than
``reset_threshold_s`` away from the estimate mean the vehicle rebooted (its boot
clock restarted): the window restarts from them.

Pure: times are arguments (host seconds from the caller's clock); no threads,
not thread-safe by itself.
"""
from __future__ import annotations

import collections
import math

import numpy as np


class NotSyncedError(RuntimeError):
    """No TIMESYNC answer has been accepted yet."""


class TimeSync:
    def __init__(self, *, window: int = 128, best_fraction: float = 0.25, min_best: int = 3,
                 max_rtt_s: float = 1.0, fit_drift: bool = True, min_drift_span_s: float = 30.0,
                 max_drift: float = 1e-3, reset_threshold_s: float = 1.0, reset_after: int = 3,
                 max_pending: int = 32):
        self.window, self.best_fraction, self.min_best = window, best_fraction, min_best
        self.max_rtt_s, self.fit_drift = max_rtt_s, fit_drift
        self.min_drift_span_s, self.max_drift = min_drift_span_s, max_drift
        self.reset_threshold_s, self.reset_after = reset_threshold_s, reset_after
        # (t_mid_host_s, rtt_s, offset_s)
        self._samples: collections.deque = collections.deque(maxlen=window)
        self._pending: collections.OrderedDict = collections.OrderedDict()
        self._max_pending = max_pending
        self._outliers: list = []
        self._a = self._b = self._t_ref = 0.0
        self.synced = False
        self.rtt_s: float | None = None      # round trip of the latest accepted reply
        self.accepted = 0
        self.rejected = 0
        self.resets = 0

    # -- exchange -------------------------------------------------------------------
    def make_request(self, t_host_s: float) -> int:
        """The ``ts1`` (host ns) to send in ``TIMESYNC(tc1=0, ts1=...)``; remembered."""
        ts1 = int(round(t_host_s * 1e9))
        self._pending[ts1] = None
        while len(self._pending) > self._max_pending:
            self._pending.popitem(last=False)
        return ts1

    def on_reply(self, tc1_ns: int, ts1_ns: int, t_host_s: float) -> float | None:
        """Feed a reply received at ``t_host_s``; returns its RTT if accepted, else None."""
        if ts1_ns not in self._pending:
            self.rejected += 1
            return None
        del self._pending[ts1_ns]
        t_send_s = ts1_ns * 1e-9
        rtt = t_host_s - t_send_s                                       # (1)
        if not 0.0 <= rtt <= self.max_rtt_s:
            self.rejected += 1
            return None
        t_mid = 0.5 * (t_send_s + t_host_s)
        offset = tc1_ns * 1e-9 - t_mid                                  # (2)
        sample = (t_mid, rtt, offset)
        if self.synced and abs(offset - self.offset_at(t_mid)) > self.reset_threshold_s:
            self._outliers.append(sample)
            if len(self._outliers) < self.reset_after:
                self.rejected += 1
                return None
            self._samples.clear()
            self._samples.extend(self._outliers)
            self.resets += 1
            self._outliers = []
        else:
            self._outliers = []
            self._samples.append(sample)
        self.accepted += 1
        self.rtt_s = rtt
        self._estimate()
        return rtt

    # -- estimate -------------------------------------------------------------------
    def _estimate(self) -> None:
        s = np.array(self._samples)
        k = min(len(s), max(self.min_best, math.ceil(self.best_fraction * len(s))))
        best = s[np.argsort(s[:, 1], kind="stable")[:k]]
        t, off = best[:, 0], best[:, 2]
        self._a, self._b, self._t_ref = float(np.median(off)), 0.0, 0.0
        if self.fit_drift and k >= 8 and t.max() - t.min() >= self.min_drift_span_s:
            t_ref = float(t.mean())
            dt = t - t_ref
            b = float(np.dot(dt, off - off.mean()) / np.dot(dt, dt))
            if abs(b) <= self.max_drift:
                self._a, self._b, self._t_ref = float(off.mean()), b, t_ref
        self.synced = True

    def offset_at(self, t_host_s: float) -> float:
        """Vehicle boot time minus host time at host time ``t_host_s``."""
        self._require()
        return self._a + self._b * (t_host_s - self._t_ref)

    @property
    def offset_s(self) -> float:
        """The offset at the latest sample (vehicle minus host)."""
        self._require()
        return self.offset_at(self._samples[-1][0])

    @property
    def drift(self) -> float:
        """Fitted rate of the vehicle clock relative to the host's, minus 1 (0 if not fitted)."""
        return self._b

    @property
    def rtt_min_s(self) -> float | None:
        return min(r for _, r, _ in self._samples) if self._samples else None

    def host_to_vehicle_s(self, t_host_s: float) -> float:
        return t_host_s + self.offset_at(t_host_s)

    def vehicle_to_host_s(self, t_vehicle_s: float) -> float:
        # t_v = t_h + a + b (t_h - t_ref)  solved for t_h
        self._require()
        return (t_vehicle_s - self._a + self._b * self._t_ref) / (1.0 + self._b)

    def _require(self) -> None:
        if not self.synced:
            raise NotSyncedError("no TIMESYNC reply accepted yet: vehicle time is unknown")
