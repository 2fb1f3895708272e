"""The sonar's range rate (groundstation.flight.perceive.SonarRate) and the vertical flow it
gives a bridge over a loss of flow near the deck (groundstation.flight.control.bridge).

Oracle: a known descent, read as the vehicle reports it (the EZ0's whole inches, then
DISTANCE_SENSOR's whole centimetres, 20 Hz, each reading seen by a 25 Hz loop that may see
one reading twice or skip one), and w_z = (v - v_t)_z / d for the relative speed that made it.
"""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from groundstation.flight.control import bridge
from groundstation.flight.perceive import SonarRate

INCH_M = 0.0254


def _reading(t_s, h_m, rng=None):
    inches = round(h_m / INCH_M + (0.0 if rng is None else rng.normal(0.0, 0.5)))
    inches = min(max(inches, 6), 254)
    return SimpleNamespace(time_boot_ms=int(round(t_s * 1000)), min_distance=15, max_distance=645,
                           current_distance=int(round(inches * INCH_M * 100)))


def _fly(h_of_t, t_end, rng=None):
    """SonarRate as the loop feeds it: at each 25 Hz step, the latest 20 Hz reading."""
    rate, out = SonarRate(), []
    for k in range(int(t_end * 25) + 1):
        t = k / 25.0
        t_read = math.floor(t * 20.0) / 20.0
        rate.add(_reading(t_read, h_of_t(t_read), rng))
        out.append((t, rate.rate_m_s()))
    return out


@pytest.mark.parametrize("speed", [0.03, 0.06, 0.15])
def test_rate_of_a_steady_descent_through_inch_steps(speed):
    rng = np.random.default_rng(7)
    out = _fly(lambda t: 0.8 - speed * t, 3.0, rng)
    rates = np.array([r for t, r in out if t >= 0.5])
    assert np.all(np.isfinite(rates))
    # 1 in steps and half an inch of noise a reading (1.5 cm rms) over a 0.6 s line of 12
    # readings: 0.015 / sqrt(12 var(t)) = 0.025 m/s rms.
    assert np.sqrt(np.mean((rates + speed) ** 2)) < 0.035
    assert np.mean(rates) == pytest.approx(-speed, abs=0.01)


def test_a_heaving_deck_is_seen_as_relative_speed():
    # Hovering 0.5 m over a deck that heaves 0.1 sin(0.6 pi t): the range changes at
    # -0.06 pi cos(0.6 pi t); a 0.6 s line lags it by ~0.3 s (plus half a reading).
    out = _fly(lambda t: 0.5 - 0.1 * math.sin(0.6 * math.pi * t), 6.0)
    t = np.array([t for t, r in out if t >= 1.0])
    r = np.array([r for tt, r in out if tt >= 1.0])
    truth = -0.1 * 0.6 * math.pi * np.cos(0.6 * math.pi * (t - 0.325))
    assert np.sqrt(np.mean((r - truth) ** 2)) < 0.03


def test_no_rate_without_enough_fresh_readings():
    rate = SonarRate()
    assert math.isnan(rate.rate_m_s())
    for k in range(5):
        rate.add(_reading(k * 0.05, 0.5))
    assert math.isnan(rate.rate_m_s())              # 5 readings: too few for a line
    rate.add(None)                                   # no sonar message yet: nothing added
    rate.add(SimpleNamespace(time_boot_ms=200, min_distance=15, max_distance=645,
                             current_distance=0))    # out of range: not a reading
    assert math.isnan(rate.rate_m_s())
    for k in range(5, 14):
        rate.add(_reading(k * 0.05, 0.5))
    assert rate.rate_m_s() == pytest.approx(0.0, abs=1e-9)
    rate.add(_reading(3.0, 0.5))                     # the next after a 2.5 s gap: stale
    assert math.isnan(rate.rate_m_s())


def test_bridge_takes_the_vertical_flow_from_the_sonar_rate():
    # Last valid flow at 0.6 m closing at 0.3 m/s; now 0.4 m closing at only 0.05 m/s (the
    # landing law slowed it): the rescaled estimate would say 0.75 1/s, the sonar 0.125.
    last = (np.array([0.1, 0.0, 0.5]), 10.0, 0.6)
    b = bridge(last, 10.5, 0.4, -0.05)
    assert b.w_ned[2] == pytest.approx(0.05 / 0.4, rel=1e-12)
    assert bridge(last, 10.5, 0.4).w_ned[2] == pytest.approx(0.5 * 0.6 / 0.4, rel=1e-12)
    assert bridge(last, 10.5, 0.4, math.nan).w_ned[2] == pytest.approx(0.75, rel=1e-12)


def test_a_deck_edge_passing_below_gives_no_rate():
    # Over the deck at 0.4 m, then past its edge: the range jumps to the floor, 0.3 m
    # further (the vehicle did not climb).  No line fits that: no rate, not +0.5 m/s.
    out = _fly(lambda t: 0.4 if t < 1.0 else 0.7, 2.0)
    around = [r for t, r in out if 1.05 <= t <= 1.5]
    assert around and all(math.isnan(r) for r in around)
    assert out[-1][1] == pytest.approx(0.0, abs=1e-9)             # a line again, 0.6 s on
