"""The closing speed on what is below: the range to it and its rate, from the sonar and the flow.

``w = (v - v_t)/d`` holds the closing speed as ``w_z d``; the sonar holds the range ``d``.
Near the deck the camera may lose the texture while the sonar still reads, and a loss of
flow is bridged on the vertical flow ``-(dd/dt)/d`` (:func:`.control.bridge`).  The sonar
alone gives that rate late and noisy: the EZ0 reads whole inches with ~1 in of echo noise,
so a least-squares line needs ~0.6 s of its 20 Hz readings and lags the rate by ~0.3 s --
over the thesis's heaving deck (0.36 m/s^2 of heave) a rate 0.1 m/s off, twice the true
one where the landing law has slowed the descent, and the law, told it closes too fast,
brakes 2 cm above the deck and hovers there (measured: brick deck, land_sine, 60 s).

So a Kalman filter on ``(d, dd/dt)`` with a constant-rate model whose white acceleration
noise covers the deck's heave and the landing law's changes (``ACCEL_SIGMA``): the sonar
measures ``d``, a valid flow frame measures ``dd/dt = -w_z d`` (1-2 % of ``w`` rms, so it
pins the rate while the flow lasts), and over a loss of flow the rate is held and the sonar
corrects it.  A sonar reading ``GATE_SIGMA`` sigmas off is not the same surface (a deck edge
passing below: the range jumps to the floor); ``RESET_AFTER`` of them in a row restart the
filter on the new surface, its rate unknown until the readings fix it.  Two states need no
library; scipy has no Kalman filter, and the update is the textbook one (Bar-Shalom,
*Estimation with Applications to Tracking*, 6.3.2: the discrete white-noise-acceleration
model).

Pure functions over :class:`Closing`; :class:`ClosingSpeed` is the loop's stateful edge.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Relative acceleration (white, 1 sigma): the deck's heave + the law's.  0.7 m/s^2: from the
# sonar alone, a steady descent's rate to 0.04 m/s rms and the thesis deck's heave to 0.08
# (1.0: 0.06 and 0.08; 0.3: 0.02 and 0.11), tests/groundstation/test_sonar_rate.py.
ACCEL_SIGMA_M_S2 = 0.7
SONAR_SIGMA_M = 0.027      # 1 in of echo noise and the inch steps (0.0073 m rms)
FLOW_SIGMA_FRAC = 0.03     # a valid frame's w_z: 3 % of it, and
FLOW_SIGMA_1_S = 0.03      # 0.03 1/s (the table's worst z error is 0.02 1/s)
# The rate is reported once its sigma is below this: from the sonar alone it settles at
# 0.08-0.1 m/s (0.1 flickered: a landing on tiles, blind, lost its rate on the deck and held).
RATE_KNOWN_SIGMA_M_S = 0.15
START_RATE_SIGMA_M_S = 1.0
GATE_SIGMA = 4.0
RESET_AFTER = 3


@dataclass(frozen=True)
class Closing:
    """The filter: ``x = (range m, rate m/s)`` at vehicle time ``t_s``, covariance ``p``."""
    t_s: float
    x: np.ndarray
    p: np.ndarray
    gated: int = 0              # sonar readings rejected in a row

    @property
    def rate_sigma_m_s(self) -> float:
        return math.sqrt(self.p[1, 1])


def start(t_s: float, range_m: float) -> Closing:
    return Closing(t_s, np.array([range_m, 0.0]),
                   np.diag([SONAR_SIGMA_M ** 2, START_RATE_SIGMA_M_S ** 2]))


def predict(k: Closing, t_s: float) -> Closing:
    """To ``t_s`` (a measurement older than the filter is taken as of now)."""
    dt = t_s - k.t_s
    if dt <= 0.0:
        return k
    f = np.array([[1.0, dt], [0.0, 1.0]])
    g = np.array([0.5 * dt * dt, dt])
    q = ACCEL_SIGMA_M_S2 ** 2 * np.outer(g, g)     # discrete white-noise acceleration
    return Closing(t_s, f @ k.x, f @ k.p @ f.T + q, k.gated)


def _update(k: Closing, h: np.ndarray, z: float, r: float) -> tuple[Closing, float]:
    """One scalar measurement ``z = h x + noise(r)``; also the innovation's squared sigmas."""
    s = float(h @ k.p @ h) + r
    nu = z - float(h @ k.x)
    gain = k.p @ h / s
    p = k.p - np.outer(gain, h @ k.p)
    return Closing(k.t_s, k.x + gain * nu, 0.5 * (p + p.T), k.gated), nu * nu / s


def add_range(k: Closing | None, t_s: float, range_m: float) -> Closing:
    """A sonar reading at vehicle time ``t_s``."""
    if k is None:
        return start(t_s, range_m)
    k = predict(k, t_s)
    new, d2 = _update(k, np.array([1.0, 0.0]), range_m, SONAR_SIGMA_M ** 2)
    if d2 <= GATE_SIGMA ** 2:
        return Closing(new.t_s, new.x, new.p, 0)
    if k.gated + 1 >= RESET_AFTER:       # another surface below: start again on it
        return start(t_s, range_m)
    return Closing(k.t_s, k.x, k.p, k.gated + 1)


def add_flow(k: Closing | None, t_s: float, w_z_1_s: float) -> Closing | None:
    """A valid frame's vertical flow at ``t_s``: the rate ``-w_z d`` (no range yet: nothing)."""
    if k is None or not math.isfinite(w_z_1_s):
        return k
    k = predict(k, t_s)
    d = max(float(k.x[0]), 0.05)
    sigma = (FLOW_SIGMA_FRAC * abs(w_z_1_s) + FLOW_SIGMA_1_S) * d
    return _update(k, np.array([0.0, 1.0]), -w_z_1_s * d, sigma * sigma)[0]


class ClosingSpeed:
    """The loop's filter, fed once a step (:meth:`step`) with the latest sonar reading (its
    vehicle time and range, NaN when out of range; taken once, by its time) and the frame's
    vertical flow when valid, in the order of their vehicle times.  :meth:`rate_m_s`: NaN
    until known."""

    def __init__(self):
        self.k: Closing | None = None
        self._sonar_t_s = -math.inf

    def step(self, sonar_t_s: float | None, sonar_h_m: float,
             t_frame_s: float | None = None, w_z_1_s: float | None = None) -> None:
        events = []
        if sonar_t_s is not None and math.isfinite(sonar_h_m) and sonar_t_s > self._sonar_t_s:
            self._sonar_t_s = sonar_t_s
            events.append((sonar_t_s, 0, sonar_h_m))
        if t_frame_s is not None and w_z_1_s is not None:
            events.append((t_frame_s, 1, w_z_1_s))
        for t, kind, value in sorted(events):
            self.k = add_range(self.k, t, value) if kind == 0 else add_flow(self.k, t, value)

    def rate_m_s(self) -> float:
        k = self.k
        if k is None or k.rate_sigma_m_s > RATE_KNOWN_SIGMA_M_S:
            return math.nan
        return float(k.x[1])
