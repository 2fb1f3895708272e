"""Flow-based hover and landing laws (thesis 4.27-4.30), in NED.

Translational model (4.27)-(4.28): ``m v' = m g e3 - u`` with the control
input ``u = T R e3`` (thrust along body z, which points down at hover, so
``u ~ m g e3`` in hover).  The measurement is the inertial average optical
flow ``w = (v - v_t)/d`` (NED, 1/s).

Hover (4.29):   ``u = kP w + kI int(w) dt + m g e3``
Landing (4.30): x, y as hover; ``u_z = m k (w_z - w*) + m g``.

Sign check.  Drifting north, ``w_x > 0``; ``u_x > 0`` then gives
``v_x' = -u_x/m < 0``: it brakes.  Descending, ``w_z = v_z/d > 0``;
``u_z > m g`` brakes the descent.  With (4.30), ``v_z' = -k (w_z - w*)``, so
``w_z -> w*`` and, since ``w_z = -h'/h``, ``h(t) = h0 exp(-w* t)``: the
constant-divergence landing.  (The thesis writes ``w = h'/h`` in 5.1.2,
which has the opposite sign to its own (4.30) with ``w* > 0``.)

Anti-windup: the integral stops growing on an axis while the thrust-vector
stage reports that axis saturated, and its contribution is bounded.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from flightmath.params import spec
from flightmath.vehicle import GRAVITY_M_S2

E3 = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class FlowGains:
    """Thesis 5.2.3 flight gains."""
    kp_n_s: tuple[float, ...] = spec((3.4, 3.4, 27.0), length=3, ge=0.0, le=1000.0, unit="N s")
    ki_n: tuple[float, ...] = spec((35.0, 35.0, 100.0), length=3, ge=0.0, le=10000.0, unit="N")
    integral_limit_n: tuple[float, ...] = spec((3.0, 3.0, 4.0), length=3, ge=0.0, le=100.0,
                                               unit="N", doc="bound on |kI int w| per axis")
    landing_k_1_s: float = spec(32.0, gt=0.0, le=1000.0, unit="1/s",
                                doc="k of (4.30): 32 in flight, 15 in thesis simulation 2")
    landing_w_star_1_s: float = spec(0.1, gt=0.0, le=5.0, unit="1/s", doc="w* of (4.30)")
    landing_pole_1_s: float = spec(2.5, ge=0.0, le=100.0, unit="1/s",
                                   doc="gain schedule: k(h) = min(k, pole * h); 0 disables")


class FlowControlState(NamedTuple):
    integral: np.ndarray = np.zeros(3)   # int w dt, per axis (s * 1/s = dimensionless)


def _integrate(state: FlowControlState, w, dt, gains: FlowGains, frozen) -> np.ndarray:
    ki = np.asarray(gains.ki_n)
    integral = state.integral + np.where(frozen, 0.0, np.asarray(w) * dt)
    # Bound the integral's contribution |kI int w| <= limit on each axis.
    limit = np.asarray(gains.integral_limit_n)
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = np.where(ki > 0, limit / np.where(ki > 0, ki, 1.0), np.inf)
    return np.clip(integral, -bound, bound)


def hover(state: FlowControlState, w_ned, dt: float, mass_kg: float, gains: FlowGains,
          saturated=(False, False, False)) -> tuple[np.ndarray, FlowControlState]:
    """(4.29): the thrust vector ``u`` (N, NED) that holds the flow at zero."""
    w = np.asarray(w_ned, dtype=float)
    integral = _integrate(state, w, dt, gains, np.asarray(saturated))
    u = np.asarray(gains.kp_n_s) * w + np.asarray(gains.ki_n) * integral + mass_kg * GRAVITY_M_S2 * E3
    return u, FlowControlState(integral)


def scheduled_landing_gain(gains: FlowGains, height_m: float) -> float:
    """``k(h) = min(k, pole h)``: the descent loop's pole stays put as ``h -> 0``.

    Linearising (4.30) about the constant-divergence descent, ``v' = -k (v/h -
    w*)`` has its pole at ``-k/h``: it runs away as the vehicle nears the deck,
    and with the loop's delay (frame period, telemetry, attitude response) it
    turns oscillatory there, which is what the thesis saw in flight (5.2.3).
    Scheduling ``k`` with the estimated height keeps the pole at ``-pole``.
    """
    if gains.landing_pole_1_s <= 0.0 or not math.isfinite(height_m):
        return gains.landing_k_1_s
    return min(gains.landing_k_1_s, gains.landing_pole_1_s * max(height_m, 0.05))


def landing(state: FlowControlState, w_ned, dt: float, mass_kg: float, gains: FlowGains,
            saturated=(False, False, False), k_1_s: float | None = None) -> tuple[np.ndarray, FlowControlState]:
    """(4.30): x, y as hover; z tracks the divergence ``w*``.  ``k_1_s``
    overrides the gain (for gain scheduling)."""
    u, new = hover(state, w_ned, dt, mass_kg, gains, saturated)
    k = gains.landing_k_1_s if k_1_s is None else k_1_s
    u[2] = mass_kg * k * (float(w_ned[2]) - gains.landing_w_star_1_s) + mass_kg * GRAVITY_M_S2
    # The z integral plays no part in landing; keep it from carrying over.
    return u, FlowControlState(np.array([new.integral[0], new.integral[1], 0.0]))
