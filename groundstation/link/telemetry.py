"""Attitude and body-rate telemetry, time-aligned to host time and interpolated.

The vehicle streams ``ATTITUDE_QUATERNION``: ``time_boot_ms``, ``q1..q4`` =
``(w, x, y, z)`` rotating body FRD into NED (our convention), and body rates
``rollspeed, pitchspeed, yawspeed`` in rad/s.  :class:`AttitudeBuffer` keeps the
last ``capacity`` samples stamped in *vehicle boot time* and maps a host instant
to vehicle time through a :class:`~groundstation.link.timesync.TimeSync` only when
asked, so a better clock estimate applies to samples already buffered.

Interpolation between the two samples that bracket ``t``, ``u = (t - t0)/(t1 - t0)``:

* attitude by slerp along the shortest path:
  ``q(u) = q0 (x) exp(u log(q0^-1 (x) q1))`` with ``log`` taking the rotation angle
  in ``[0, pi]`` (so ``q1`` and ``-q1``, the same rotation, give the same result);
* body rates linearly.

Outside the buffered span: ``None`` before the first sample, and after the last
one for more than ``hold_s`` (default 25 ms, about one sample period at 50 Hz).
Within ``hold_s`` after the last sample the attitude is propagated with the last
body rate held constant, ``q_last (x) exp(omega_last dt)`` (exact for a constant
rate, the same model as the firmware's integrator), and the rate is held.  A
bracket wider than ``max_gap_s`` (samples lost on the radio) gives ``None``
rather than an interpolation across the hole.

Samples must arrive in time order: an older or equal timestamp is dropped, except
that one more than ``reboot_s`` older than the newest means the vehicle rebooted
and clears the buffer.  Pure and single-threaded: the client locks around it.
"""
from __future__ import annotations

import numpy as np

from flightmath import quaternion as quat


def slerp(q0: np.ndarray, q1: np.ndarray, u: float) -> np.ndarray:
    """Shortest-path spherical interpolation of unit quaternions, ``u`` in [0, 1]."""
    rv = quat.to_rotvec(quat.mul(quat.conj(q0), q1))   # angle in [0, pi]: shortest
    return quat.normalize(quat.mul(q0, quat.from_rotvec(u * rv)))


class AttitudeBuffer:
    def __init__(self, timesync=None, *, capacity: int = 256, hold_s: float = 0.025,
                 max_gap_s: float = 0.25, reboot_s: float = 1.0):
        if capacity < 2:
            raise ValueError(f"capacity must be at least 2, got {capacity}")
        self.timesync = timesync
        self.capacity, self.hold_s, self.max_gap_s, self.reboot_s = (capacity, hold_s, max_gap_s,
                                                                     reboot_s)
        # Each sample is written at i and i + capacity, so the newest `capacity`
        # samples are always one contiguous slice [start, start + n).
        self._t = np.empty(2 * capacity)
        self._q = np.empty((2 * capacity, 4))
        self._w = np.empty((2 * capacity, 3))
        self._count = 0          # samples written since the last clear
        self.dropped = 0
        self.reboots = 0

    def __len__(self) -> int:
        return min(self._count, self.capacity)

    def clear(self) -> None:
        self._count = 0

    def _view(self):
        n = len(self)
        start = (self._count - n) % self.capacity
        sl = slice(start, start + n)
        return self._t[sl], self._q[sl], self._w[sl]

    @property
    def span_vehicle_s(self) -> tuple[float, float] | None:
        if not len(self):
            return None
        t, _, _ = self._view()
        return float(t[0]), float(t[-1])

    def add(self, t_vehicle_s: float, q, omega_rad_s) -> bool:
        """Append a sample; returns False if it was dropped as out of order."""
        q = np.asarray(q, dtype=float)
        n2 = float(q @ q)
        if not np.isfinite(n2) or n2 < 1e-12 or not np.all(np.isfinite(omega_rad_s)):
            self.dropped += 1
            return False
        if self._count:
            last = self._t[(self._count - 1) % self.capacity]
            if t_vehicle_s <= last:
                if last - t_vehicle_s > self.reboot_s:
                    self.reboots += 1
                    self.clear()
                else:
                    self.dropped += 1
                    return False
        i = self._count % self.capacity
        qn = q / np.sqrt(n2)
        for j in (i, i + self.capacity):
            self._t[j] = t_vehicle_s
            self._q[j] = qn
            self._w[j] = omega_rad_s
        self._count += 1
        return True

    def add_message(self, msg) -> bool:
        """Append an ``ATTITUDE_QUATERNION`` message (``repr_offset_q`` is ignored)."""
        return self.add(msg.time_boot_ms * 1e-3, (msg.q1, msg.q2, msg.q3, msg.q4),
                        (msg.rollspeed, msg.pitchspeed, msg.yawspeed))

    def at_vehicle_time(self, t_vehicle_s: float):
        """``(q, omega)`` at a vehicle boot time, or None (see the module docstring)."""
        if not len(self):
            return None
        t, q, w = self._view()
        if t_vehicle_s < t[0]:
            return None
        if t_vehicle_s >= t[-1]:
            dt = t_vehicle_s - t[-1]
            if dt > self.hold_s:
                return None
            return quat.integrate(q[-1], w[-1], dt), w[-1].copy()
        k = int(np.searchsorted(t, t_vehicle_s, side="right"))   # t[k-1] <= t < t[k]
        t0, t1 = t[k - 1], t[k]
        if t1 - t0 > self.max_gap_s:
            return None
        u = (t_vehicle_s - t0) / (t1 - t0)
        return slerp(q[k - 1], q[k], u), (1.0 - u) * w[k - 1] + u * w[k]

    def rate_increment(self, t0_vehicle_s: float, t1_vehicle_s: float):
        """The body rotation from ``t0`` to ``t1`` integrated from the reported
        body rates alone (``q(t0)^-1 (x) q(t1)`` of a gyro-only attitude), or None.

        Differencing the reported attitudes instead would carry the observer's
        accelerometer correction, which in accelerated flight is a spurious
        rotation of ~k1 a/g rad/s: several pixels per frame of false flow.
        The rate is taken piecewise linear between samples and each piece is
        integrated with the exact exponential at its midpoint rate.
        """
        if not len(self) or t1_vehicle_s < t0_vehicle_s:
            return None
        t, _, w = self._view()
        if t0_vehicle_s < t[0] or t1_vehicle_s > t[-1] + self.hold_s:
            return None
        cuts = np.concatenate([[t0_vehicle_s], t[(t > t0_vehicle_s) & (t < t1_vehicle_s)],
                               [t1_vehicle_s]])
        dq = np.array([1.0, 0.0, 0.0, 0.0])
        for a, b in zip(cuts[:-1], cuts[1:]):
            if b > a:
                mid = 0.5 * (a + b)
                k = int(np.clip(np.searchsorted(t, mid), 1, len(t) - 1))
                u = min(max((mid - t[k - 1]) / max(t[k] - t[k - 1], 1e-9), 0.0), 1.0)
                dq = quat.integrate(dq, (1.0 - u) * w[k - 1] + u * w[k], b - a)
        return dq

    def attitude_at(self, t_host_s: float):
        """``(q, omega)`` at a host-clock instant, or None (no sync yet, or outside the span)."""
        if self.timesync is None or not self.timesync.synced:
            return None
        return self.at_vehicle_time(self.timesync.host_to_vehicle_s(t_host_s))

    def attitude_increment(self, t0_host_s: float, t1_host_s: float):
        """``q(t0)^-1 (x) q(t1)``: body attitude at ``t1`` relative to ``t0``, or None.

        It rotates vectors from body axes at ``t1`` into body axes at ``t0``
        (``v_b0 = R(dq) v_b1``): what derotates flow measured between two frames.
        """
        a, b = self.attitude_at(t0_host_s), self.attitude_at(t1_host_s)
        if a is None or b is None:
            return None
        return quat.mul(quat.conj(a[0]), b[0])
