"""Flow-based hover and landing laws (thesis 4.27-4.30), in NED.

Translational model (4.27)-(4.28): ``m v' = m g e3 - u`` with the control
input ``u = T R e3`` (thrust along body z, which points down at hover, so
``u ~ m g e3`` in hover).  The measurement is the inertial average optical
flow ``w = (v - v_t)/d`` (NED, 1/s).

Hover (4.29):   ``u = kP w + kI int(w) dt + m g e3``
Landing (4.30): x, y as hover; ``u_z = m k (w_z - w*) + m g``, plus a slow
integral on the descent-rate error (see :func:`landing`: not the thesis's).

Sign check.  Drifting north, ``w_x > 0``; ``u_x > 0`` then gives
``v_x' = -u_x/m < 0``: it brakes.  Descending, ``w_z = v_z/d > 0``;
``u_z > m g`` brakes the descent.  With (4.30), ``v_z' = -k (w_z - w*)``, so
``w_z -> w*`` and, since ``w_z = -h'/h``, ``h(t) = h0 exp(-w* t)``: the
constant-divergence landing.  (The thesis writes ``w = h'/h`` in 5.1.2,
which has the opposite sign to its own (4.30) with ``w* > 0``.)

Anti-windup: the integral stops growing on an axis while the thrust-vector
stage reports that axis saturated, and its contribution is bounded.

Gains.  The thesis's flight gains (5.2.3: kP = (3.4, 3.4, 27) N s, kI = (35,
35, 100) N, k = 32) are :data:`THESIS_GAINS`.  In this loop -- 25 Hz frames,
~60-100 ms from exposure to the setpoint on the vehicle, an attitude loop
(4.10) whose dominant pole is at ~2.7 rad/s with the thesis's Gamma = 0.8,
alpha = 4.2 (complex, 12.5 rad/s, with the firmware's default Gamma = 0.3), and
rotors with a 40 ms lag -- they have no stability margin: the z loop's
crossover is kP_z/(m h) = 22 rad/s at 1 m (phase margin -20 to -60 deg), and
the x-y integral (kI/m = 28 s^-2 per metre of height) sits above the
attitude loop's bandwidth.  In SITL they limit-cycle between the thrust
clamps within a second (measured; tests/groundstation/test_control.py
reproduces it on a delayed linear model).  The defaults, :class:`FlowGains`,
are chosen on the same model for >= 35 deg of phase margin at 1 m and are
*scheduled on the height* ``h`` (sonar, relative to the deck): ``w = v/h``
makes every flow loop's gain grow as ``1/h``, so each gain is multiplied by
``min(1, h/h_ref)``, which keeps the loop's crossover where it was designed
at ``h_ref`` all the way down.  The landing gain uses the same idea,
``k(h) = min(k, pole h)`` (see :func:`scheduled_landing_gain`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from flightmath.params import spec
from flightmath.vehicle import GRAVITY_M_S2

E3 = np.array([0.0, 0.0, 1.0])
MIN_HEIGHT_M = 0.05   # the schedules and the landing integral treat a lower sonar height as this


@dataclass(frozen=True)
class FlowGains:
    """The flow laws' gains; the defaults are the flown ones (see the module
    docstring for why they differ from the thesis's, :data:`THESIS_GAINS`)."""
    kp_n_s: tuple[float, ...] = spec((1.5, 1.5, 4.0), length=3, ge=0.0, le=1000.0, unit="N s")
    ki_n: tuple[float, ...] = spec((0.5, 0.5, 2.0), length=3, ge=0.0, le=10000.0, unit="N")
    integral_limit_n: tuple[float, ...] = spec((3.0, 3.0, 4.0), length=3, ge=0.0, le=100.0,
                                               unit="N", doc="bound on |kI int w| per axis")
    landing_k_1_s: float = spec(32.0, gt=0.0, le=1000.0, unit="1/s",
                                doc="k of (4.30): 32 in flight, 15 in thesis simulation 2")
    landing_w_star_1_s: float = spec(0.1, gt=0.0, le=5.0, unit="1/s", doc="w* of (4.30)")
    landing_pole_1_s: float = spec(2.5, ge=0.0, le=100.0, unit="1/s",
                                   doc="gain schedule: k(h) = min(k, pole * h); 0 disables")
    landing_ki_1_s2: float = spec(1.0, ge=0.0, le=100.0, unit="1/s^2",
                                  doc="integral on the descent-rate error h (w_z - w*); 0: (4.30) as printed")
    landing_integral_limit: float = spec(0.1, ge=0.0, le=1.0,
                                         doc="bound on the landing integral's thrust, a fraction of m g")
    schedule_height_m: float = spec(1.0, ge=0.0, le=100.0, unit="m",
                                    doc="hover gains times min(1, h / this); 0 disables")
    climb_rate_m_s: float = spec(0.4, gt=0.0, le=3.0, unit="m/s", doc="take-off climb rate")
    climb_slowdown_1_s: float = spec(1.0, gt=0.0, le=20.0, unit="1/s",
                                     doc="climb rate = min(rate, this * height still to go)")


# Thesis 5.2.3, as flown on the APM vehicle; unstable in this loop (module docstring).
THESIS_GAINS = FlowGains(kp_n_s=(3.4, 3.4, 27.0), ki_n=(35.0, 35.0, 100.0), landing_k_1_s=32.0,
                         landing_pole_1_s=0.0, schedule_height_m=0.0, landing_ki_1_s2=0.0)


class FlowControlState(NamedTuple):
    integral: np.ndarray = np.zeros(3)   # int w dt, per axis (s * 1/s = dimensionless)
    landing_m: float = 0.0               # int h (w_z - w*) dt in LAND (m): the descent-rate error


def _integrate(state: FlowControlState, w, dt, gains: FlowGains, frozen) -> np.ndarray:
    ki = np.asarray(gains.ki_n)
    integral = state.integral + np.where(frozen, 0.0, np.asarray(w) * dt)
    # Bound the integral's contribution |kI int w| <= limit on each axis.
    limit = np.asarray(gains.integral_limit_n)
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = np.where(ki > 0, limit / np.where(ki > 0, ki, 1.0), np.inf)
    return np.clip(integral, -bound, bound)


def height_scale(gains: FlowGains, height_m: float) -> float:
    """``min(1, h / h_ref)``: the factor on the hover gains at height ``h``.

    1 (no scheduling) when disabled or the height is unknown."""
    if gains.schedule_height_m <= 0.0 or not math.isfinite(height_m):
        return 1.0
    return min(1.0, max(height_m, MIN_HEIGHT_M) / gains.schedule_height_m)


def hover(state: FlowControlState, w_ned, dt: float, mass_kg: float, gains: FlowGains,
          saturated=(False, False, False), height_m: float = math.nan
          ) -> tuple[np.ndarray, FlowControlState]:
    """(4.29): the thrust vector ``u`` (N, NED) that holds the flow at zero,
    with the gains scaled by :func:`height_scale` (``height_m`` NaN: unscaled)."""
    w = np.asarray(w_ned, dtype=float)
    integral = _integrate(state, w, dt, gains, np.asarray(saturated))
    c = height_scale(gains, height_m)
    u = c * (np.asarray(gains.kp_n_s) * w + np.asarray(gains.ki_n) * integral) \
        + mass_kg * GRAVITY_M_S2 * E3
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
    return min(gains.landing_k_1_s, gains.landing_pole_1_s * max(height_m, MIN_HEIGHT_M))


def landing(state: FlowControlState, w_ned, dt: float, mass_kg: float, gains: FlowGains,
            saturated=(False, False, False), height_m: float = math.nan
            ) -> tuple[np.ndarray, FlowControlState]:
    """(4.30): x, y as hover; z tracks the divergence ``w*``, with ``k`` from
    :func:`scheduled_landing_gain` at ``height_m`` (NaN: the fixed ``k``), plus
    ``m ki int h (w_z - w*) dt``.

    Why the integral.  The link sends thrust as a fraction of the model's maximum, so a
    vehicle with a thrust-to-weight ratio ``(1 + e)`` times the model's gets ``(1 + e)``
    times the newtons asked, and (4.30) as printed, P-only about ``m g``, settles where
    ``k(h) (w_z - w*) = -e g / (1 + e)``: with ``k(h) = pole h`` and ``w_z = 0`` a hover at
    ``h = e g / ((1 + e) pole w*)`` -- 0.39 m for ``e`` = 1 %, the landing that never ends
    which the robustness sweep found whenever ``T/W > 1.01``.  ``h (w_z - w*)`` is the
    descent-rate error relative to the deck (m/s), and with the scheduled gain the
    vertical loop is ``m pole`` on it; the integral makes it a PI, ``s^2 + pole s + ki``
    (roots -0.5 and -2 1/s with the defaults), that takes out a thrust error in ~2 s and
    leaves the response to a deck's heave (1-2 rad/s) nearly as it was (on a point mass
    over land_sine's deck: 0.118 m/s relative at 0.15 m instead of 0.110;
    tests/groundstation/test_landing_thrust_error.py).  It integrates only with a sonar
    height, stops while the thrust is clamped, and is bounded to
    ``landing_integral_limit`` of ``m g``."""
    u, new = hover(state, w_ned, dt, mass_kg, gains, saturated, height_m)
    k = scheduled_landing_gain(gains, height_m)
    err = float(w_ned[2]) - gains.landing_w_star_1_s
    acc = state.landing_m
    if gains.landing_ki_1_s2 > 0.0 and math.isfinite(height_m) and not saturated[2]:
        bound = gains.landing_integral_limit * GRAVITY_M_S2 / gains.landing_ki_1_s2
        acc = min(max(acc + max(height_m, MIN_HEIGHT_M) * err * dt, -bound), bound)
    u[2] = mass_kg * k * err + mass_kg * gains.landing_ki_1_s2 * acc + mass_kg * GRAVITY_M_S2
    # The hover's z integral plays no part in landing; keep it from carrying over.
    return u, FlowControlState(np.array([new.integral[0], new.integral[1], 0.0]), acc)


def climb(state: FlowControlState, w_ned, dt: float, mass_kg: float, gains: FlowGains,
          saturated=(False, False, False), height_m: float = math.nan,
          target_height_m: float = 1.0) -> tuple[np.ndarray, FlowControlState]:
    """Take-off on flow: x, y as hover (so it holds the spot it lifts off
    from); z climbs to ``target_height_m`` at
    ``v = min(climb_rate, slowdown * (target - h))``.

    ``h w_z`` is the climb rate relative to the deck (``w_z = v_z/h``), so
    ``u_z = m pole (h w_z + v) + m g`` is the scheduled landing law with the
    divergence target replaced by a climb rate: the same pole, ``-pole``.
    Unknown height: ``u_z = m g`` (hold what it has)."""
    u, new = hover(state, w_ned, dt, mass_kg, gains, saturated, height_m)
    if math.isfinite(height_m):
        v = min(gains.climb_rate_m_s, gains.climb_slowdown_1_s * max(target_height_m - height_m, 0.0))
        pole = gains.landing_pole_1_s if gains.landing_pole_1_s > 0 else gains.climb_slowdown_1_s
        u[2] = mass_kg * pole * (height_m * float(w_ned[2]) + v) + mass_kg * GRAVITY_M_S2
    else:
        u[2] = mass_kg * GRAVITY_M_S2
    return u, FlowControlState(np.array([new.integral[0], new.integral[1], 0.0]))
