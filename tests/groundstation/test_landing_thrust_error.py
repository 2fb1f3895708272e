"""The landing law (4.30) on a vehicle whose rotors give ``(1 + e)`` times the thrust the
model says (a thrust-to-weight error: battery, propellers, payload), on a vertical point
mass through the real control stage (``flight.control.flow_setpoint``, the setpoint's
thrust and attitude): P-only as printed it hangs at the closed-form height
``e g / ((1 + e) pole w*)``; with the descent-rate integral it lands at ``w*``."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

import flowland_configs
from flightmath.params import load
from flightmath.quaternion import rotate
from flightmath.vehicle import GRAVITY_M_S2, Vehicle
from groundstation import mission as ms
from groundstation.control.flow_control import FlowControlState, FlowGains, landing
from groundstation.flight.control import ControlContext, ControlState, flow_setpoint

VEHICLE = load(flowland_configs.path("vehicle.toml"), Vehicle)
M, G = VEHICLE.mass_kg, GRAVITY_M_S2
DT = 0.04                                # 25 Hz frames
P_ONLY = FlowGains(landing_ki_1_s2=0.0)  # (4.30) as printed


def _land(excess, gains=FlowGains(), t_end=40.0, h0=1.0, deck=lambda t: (0.0, 0.0)):
    """LAND from rest at ``h0`` above a deck at height/rate ``deck(t)``; the rotors give
    ``(1 + excess)`` x the setpoint's thrust, held for a frame (exact double integration),
    with ideal flow ``w = (v - v_deck)/h`` and sonar.  Returns (times, heights above deck)."""
    ctx = ControlContext(VEHICLE, gains, ms.MissionParams(), math.radians(20.0))
    state = ControlState(law=ms.Law.LAND)
    z, vz = -h0 - deck(0.0)[0], 0.0                      # NED, floor at 0
    ts, hs = [], []
    t = 0.0
    while t < t_end:
        deck_h, deck_rate = deck(t)
        h = -z - deck_h
        if h <= 0.0:
            break
        w = np.array([0.0, 0.0, (vz + deck_rate) / h])    # NED: the deck rises at deck_rate
        state, _, sp = flow_setpoint(state, SimpleNamespace(t_s=t, w_ned=w), h, ctx)
        a = G - (1.0 + excess) * sp.thrust_n * rotate(sp.q, np.array([0.0, 0.0, 1.0]))[2] / M
        z, vz = z + vz * DT + 0.5 * a * DT * DT, vz + a * DT
        t += DT
        ts.append(t)
        hs.append(h)
    return np.array(ts), np.array(hs)


def _rate_at(t, h, height):
    i = int(np.searchsorted(-h, -height))
    return -(h[i + 1] - h[i - 1]) / (t[i + 1] - t[i - 1])


def test_p_only_landing_hangs_at_the_closed_form_height():
    # (1+e)(m g + m pole h (w - w*)) = m g at w = 0:  h = e g / ((1 + e) pole w*).
    e = 0.01
    _, h = _land(e, P_ONLY, t_end=80.0)                     # approached exponentially
    h_stall = e * G / ((1 + e) * P_ONLY.landing_pole_1_s * P_ONLY.landing_w_star_1_s)
    assert h_stall == pytest.approx(0.3885, abs=1e-3)
    assert h[-1] == pytest.approx(h_stall, rel=0.005)
    assert np.ptp(h[-100:]) < 0.002                         # it hangs there: no landing


@pytest.mark.parametrize("excess, heights, rel", [
    (0.05, (0.3, 0.15), 0.15), (0.02, (0.3, 0.15), 0.15), (0.0, (0.3, 0.15), 0.15),
    (-0.02, (0.3, 0.15), 0.15), (-0.05, (0.15,), 0.4)])    # a deficit descends faster at first
def test_with_the_integral_it_descends_at_the_divergence_target(excess, heights, rel):
    t, h = _land(excess)
    assert h[-1] < 0.1                                      # below the gear height: down
    # Near the deck the thrust error is gone: the descent follows h' = -w* h.
    for height in heights:
        assert _rate_at(t, h, height) == pytest.approx(FlowGains().landing_w_star_1_s * height,
                                                       rel=rel), height


def test_the_integral_is_bounded_and_frozen_while_the_thrust_is_clamped():
    g = FlowGains()
    bound = g.landing_integral_limit * G / g.landing_ki_1_s2
    s = FlowControlState(np.zeros(3))
    for _ in range(2000):                                   # a stalled descent for 80 s
        _, s = landing(s, [0.0, 0.0, 0.0], DT, M, g, height_m=0.5)
    assert s.landing_m == pytest.approx(-bound)
    u, frozen = landing(s, [0.0, 0.0, 0.5], DT, M, g, saturated=(False, False, True), height_m=0.5)
    assert frozen.landing_m == s.landing_m
    # Bounded thrust: m g (1 - limit) at the bound, with no flow error on top.
    u, _ = landing(s, [0.0, 0.0, g.landing_w_star_1_s], DT, M, g, saturated=(False, False, True),
                   height_m=0.5)
    assert u[2] == pytest.approx(M * G * (1 - g.landing_integral_limit))
    # No sonar: nothing integrated.
    _, blind = landing(FlowControlState(np.zeros(3)), [0.0, 0.0, 0.0], DT, M, g)
    assert blind.landing_m == 0.0


def test_on_a_heaving_deck_the_touchdown_is_as_soft_as_without_the_integral():
    # land_sine's deck: 0.1 m at 0.3 Hz.  The integral's roots (-0.5, -2 1/s) leave the
    # heave response nearly alone: the relative descent rate at 0.15 m within 1 cm/s.
    omega = 2 * math.pi * 0.3

    def deck(t):
        return 0.3 + 0.1 * math.sin(omega * t), 0.1 * omega * math.cos(omega * t)
    t_pi, h_pi = _land(0.0, deck=deck)
    t_p, h_p = _land(0.0, P_ONLY, deck=deck)
    assert h_pi[-1] < 0.1 and h_p[-1] < 0.1
    assert abs(_rate_at(t_pi, h_pi, 0.15) - _rate_at(t_p, h_p, 0.15)) < 0.01
