"""The last centimetres with the camera blind, over the thesis's heaving deck.

A brick deck seen from 0.25 m is one uniform face: the flow is invalid there and the control
stage bridges it (``flight.control.bridge``) on the closing speed of ``flight.closing``.  A
vertical point mass through the real control stage (``flow_setpoint``, the setpoint's
thrust), over ``z_G = 0.1 sin(0.6 pi t)`` (thesis simulation 2), with the EZ0 as the vehicle
has it (whole inches, 1 in rms of echo noise, 20 Hz, seeded) and the ideal flow above the
blind height.  Physics is the oracle: the gear must reach the deck, and gently.

Found in the SITL (brick deck, land_sine): with the integrals learning from bridged frames,
the vehicle hovered 3-25 cm over the deck for 100 s -- the flow is lost as the deck closes
in, and the held rate says "closing" after the deck has turned, so the landing integral
learnt to hold it up.  The integrals learn from measured flow only.
"""
import math
from types import SimpleNamespace

import numpy as np
import pytest

import flowland_configs
from flightmath.params import load
from flightmath.quaternion import rotate
from flightmath.vehicle import GRAVITY_M_S2, Vehicle
from groundstation import mission as ms
from groundstation.control.flow_control import FlowGains
from groundstation.flight.closing import ClosingSpeed
from groundstation.flight.control import ControlContext, ControlState, bridge, flow_setpoint

VEHICLE = load(flowland_configs.path("vehicle.toml"), Vehicle)
M, G = VEHICLE.mass_kg, GRAVITY_M_S2
DT = 0.04
GEAR_M = 0.152            # the sonar's range with the gear on the deck (its 6 in minimum)
INCH_M = 0.0254
OMEGA = 0.6 * math.pi


def _deck(t):
    return 0.1 * math.sin(OMEGA * t), 0.1 * OMEGA * math.cos(OMEGA * t)


def _fly(seed, blind_m, t_end=120.0, h0=0.6, deck=_deck):
    """LAND from rest ``h0`` (gear) above the heaving deck; the flow is invalid while the
    sonar's true range is below ``blind_m``.  -> (time of contact or None, closing speed
    there, fraction of frames bridged)."""
    rng = np.random.default_rng(seed)
    ctx = ControlContext(VEHICLE, FlowGains(), ms.MissionParams(), math.radians(20.0))
    state, closing = ControlState(law=ms.Law.LAND), ClosingSpeed()
    z, vz = -(h0 + deck(0.0)[0]), 0.0                  # NED z of the gear, deck mean at 0
    t, bridged, frames = 0.0, 0, 0
    while t < t_end:
        deck_h, deck_rate = deck(t)
        gear = -z - deck_h
        if gear <= 0.0:
            return t, vz + deck_rate, bridged / max(frames, 1)
        rng_m = gear + GEAR_M
        t_read = math.floor(t * 20.0) / 20.0
        inches = min(max(round(rng_m / INCH_M + rng.normal()), 6), 254)
        sonar = int(round(inches * INCH_M * 100)) / 100.0
        w = np.array([0.0, 0.0, (vz + deck_rate) / rng_m])
        valid = rng_m >= blind_m
        closing.step(t_read, sonar, t if valid else None, w[2] if valid else None)
        est = SimpleNamespace(t_s=t, w_ned=w) if valid else \
            bridge(state.last_w, t, sonar, closing.rate_m_s())
        bridged += not valid
        frames += 1
        state, _, sp = flow_setpoint(state, est, sonar, ctx)
        a = G - sp.thrust_n * rotate(sp.q, np.array([0.0, 0.0, 1.0]))[2] / M
        z, vz = z + vz * DT + 0.5 * a * DT * DT, vz + a * DT
        t += DT
    return None, None, bridged / max(frames, 1)


@pytest.mark.parametrize("seed", range(4))
def test_blind_below_a_quarter_metre_the_gear_still_reaches_the_deck_gently(seed):
    t_contact, speed, bridged = _fly(seed, blind_m=0.25)
    assert t_contact is not None and t_contact < 30.0     # without the freeze: 47-83 s, or never
    assert speed <= 0.2
    assert bridged > 0.05                       # the blind stretch was flown, not skipped


def test_blind_from_the_hover_height_a_static_deck_is_reached_in_seconds():
    """Tiles below 0.6 m: the camera sees one plain face and the whole descent is blind.
    On w* alone (0.05 m/s at 0.5 m) the deck is 13 s away, and an attitude error of a tenth
    of a degree drifts 1.7 m meanwhile; blind for over land_blind_after_s the descent closes
    at land_blind_speed_m_s (0.1 m/s) at least: ~5 s, gently."""
    t_contact, speed, bridged = _fly(0, blind_m=0.6, h0=0.5, deck=lambda t: (0.0, 0.0))
    assert bridged > 0.7
    assert t_contact is not None and t_contact < 7.0     # on w* alone: 12.1 s
    assert speed <= 0.15


def test_with_the_flow_all_the_way_down_it_lands_as_before():
    t_contact, speed, bridged = _fly(0, blind_m=0.0)
    assert bridged == 0.0
    assert t_contact is not None and speed <= 0.2


def test_over_a_loss_of_flow_the_lateral_trim_force_is_held_as_the_height_drops():
    """The lateral integral trims a steady force (here a side force of 2 % of the weight:
    a centre-of-mass offset, a breeze).  Point mass in x at a fixed attitude response: flown
    on the flow at 0.55 m until trimmed, then blind (bridged) while the height drops to 0.15 m
    in 6 s.  The gain schedule scales the integral's part with the height; the trim force
    must not go with it: the drift over the blind 6 s stays within 3 cm (losing 73 % of the
    trim, 0.5 * 0.73 * 0.02 g * 36 = 2.6 m)."""
    ctx = ControlContext(VEHICLE, FlowGains(), ms.MissionParams(), math.radians(20.0))
    state = ControlState(law=ms.Law.HOVER)
    side = 0.02 * M * G
    x = vx = 0.0
    t = 0.0
    drift_from = None
    while t < 26.0:
        blind = t >= 20.0
        h = 0.55 if not blind else max(0.15, 0.55 - (t - 20.0) * 0.4 / 6.0)
        w = np.array([vx / h, 0.0, 0.0])
        est = (bridge(state.last_w, t, h) if blind else SimpleNamespace(t_s=t, w_ned=w))
        if blind and drift_from is None:
            drift_from = x
        state, u, sp = flow_setpoint(state, est, h, ctx)
        f = sp.thrust_n * rotate(sp.q, np.array([0.0, 0.0, -1.0]))   # NED force of the rotors
        a = (f[0] + side) / M
        x, vx = x + vx * DT + 0.5 * a * DT * DT, vx + a * DT
        t += DT
    assert abs(vx) < 0.02 and abs(x - drift_from) < 0.03
