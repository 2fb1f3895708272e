"""Relative height and position from the flow alone (thesis 5.1).

With ``w = (v - v_t)/h`` and ``w_z = -h'/h`` (NED, h the height above the
platform):

    h(t)/h0 = exp(-int_0^t w_z dt)
    (xi(t) - xi0)/h0 = int_0^t w exp(-int_0^tau w_z) dtau    (horizontal part)

the position of the vehicle relative to the platform, in units of the height
at the start.  Integrated with the trapezoidal rule between flow samples; the
sonar gives ``h0`` when it is needed in metres.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class FlowOdometry(NamedTuple):
    t_s: float
    log_h_ratio: float            # ln(h/h0) = -int w_z
    position_over_h0: np.ndarray  # (x, y) relative to the start, over h0
    w_last: np.ndarray

    @property
    def h_ratio(self) -> float:
        return math.exp(self.log_h_ratio)


def start(t_s: float, w_ned) -> FlowOdometry:
    return FlowOdometry(t_s, 0.0, np.zeros(2), np.asarray(w_ned, dtype=float))


def update(odo: FlowOdometry, t_s: float, w_ned) -> FlowOdometry:
    w = np.asarray(w_ned, dtype=float)
    dt = t_s - odo.t_s
    if dt <= 0:
        return odo
    log_h = odo.log_h_ratio - 0.5 * dt * (odo.w_last[2] + w[2])
    # Trapezoid on w_xy * h/h0, with h/h0 at both ends.
    f0 = odo.w_last[:2] * math.exp(odo.log_h_ratio)
    f1 = w[:2] * math.exp(log_h)
    return FlowOdometry(t_s, log_h, odo.position_over_h0 + 0.5 * dt * (f0 + f1), w)
