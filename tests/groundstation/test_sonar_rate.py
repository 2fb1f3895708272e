"""The closing speed on what is below (groundstation.flight.closing: a Kalman filter on the
sonar's range and the flow's ``w_z d``) and the vertical flow it gives a bridge over a loss of
flow near the deck (groundstation.flight.control.bridge).

Oracle: a known relative motion ``d(t)``, read as the vehicle reports it (the EZ0's whole
inches with its echo noise, then DISTANCE_SENSOR's whole centimetres, 20 Hz, each reading
seen by a 25 Hz loop that may see one reading twice or skip one), and a valid frame's
``w_z = -d'/d`` with 2 % noise; the truth's own derivative is what the rate is held to.
"""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from groundstation.flight import closing as cl
from groundstation.flight.control import bridge
from groundstation.flight.perceive import feed_closing

INCH_M = 0.0254


def _reading(t_s, h_m, rng=None, noise_in=1.0):
    inches = round(h_m / INCH_M + (0.0 if rng is None else rng.normal(0.0, noise_in)))
    inches = min(max(inches, 6), 254)
    return SimpleNamespace(time_boot_ms=int(round(t_s * 1000)), min_distance=15, max_distance=645,
                           current_distance=int(round(inches * INCH_M * 100)))


def _frame(t_s, w_z):
    return SimpleNamespace(valid=True, t_s=t_s, w_ned=np.array([0.0, 0.0, w_z]))


def _fly(d_of_t, t_end, rng=None, flow=lambda t: False, dt=1e-4):
    """The filter as the loop feeds it: at each 25 Hz step the latest 20 Hz reading and,
    where ``flow(t)``, the frame's w_z; -> (t, rate estimate, true rate) per step."""
    k, out = cl.ClosingSpeed(), []
    for n in range(int(t_end * 25) + 1):
        t = n / 25.0
        t_read = math.floor(t * 20.0) / 20.0
        rate = (d_of_t(t + dt) - d_of_t(t - dt)) / (2 * dt)
        w = -rate / d_of_t(t) * (1.0 + (0.02 * rng.normal() if rng is not None else 0.0))
        feed_closing(k, _reading(t_read, d_of_t(t_read), rng), _frame(t, w) if flow(t) else None)
        out.append((t, k.rate_m_s(), rate))
    return out


def _rms(out, t0, t1=math.inf):
    e = [r - truth for t, r, truth in out if t0 <= t <= t1]
    assert e and np.all(np.isfinite(e))
    return float(np.sqrt(np.mean(np.square(e))))


@pytest.mark.parametrize("speed", [0.03, 0.06, 0.15])
def test_rate_of_a_steady_descent_from_the_sonar_alone(speed):
    rng = np.random.default_rng(7)
    out = _fly(lambda t: 1.0 - speed * t, 4.0, rng)
    # 1 in rms of echo noise a reading at 20 Hz: the filter settles to ~0.04 m/s rms
    # (its bandwidth is set by ACCEL_SIGMA, for the deck's heave); on average it is right.
    assert _rms(out, 1.0) < 0.06
    assert np.mean([r for t, r, _ in out if t >= 1.0]) == pytest.approx(-speed, abs=0.015)


def test_the_flow_pins_the_rate_and_the_sonar_holds_it_over_a_loss():
    """Descending over the thesis's heaving deck, d = 0.6 - 0.1 t - 0.1 sin(0.6 pi t): with
    the flow, the rate is the flow's (2 % of it, a few mm/s); through a 0.4 s loss of flow
    it is held, and the deck's heave (0.36 m/s^2) moves it by at most 0.36 * 0.4 = 0.14 m/s
    -- the filter stays within that while the sonar catches up."""
    rng = np.random.default_rng(3)
    d = lambda t: 0.6 - 0.1 * t - 0.1 * math.sin(0.6 * math.pi * t)   # noqa: E731
    out = _fly(d, 3.0, rng, flow=lambda t: not 2.0 < t < 2.4)
    assert _rms(out, 0.5, 2.0) < 0.012
    gap = [abs(r - truth) for t, r, truth in out if 2.0 < t < 2.4]
    assert max(gap) < 0.36 * 0.4 + 0.01
    assert _rms(out, 2.6) < 0.012                     # the flow is back: pinned again


def test_a_heaving_deck_from_the_sonar_alone():
    """Hovering 0.5 m over the heaving deck with no flow: the rate swings by 0.19 m/s.  A
    least-squares line through 0.6 s of readings lags it by 0.3 s, 0.075 m/s rms, and
    adds 0.045 of the echo noise: 0.087 m/s.  The filter is no better than that by much
    (0.08): the sonar alone cannot follow the heave, which is why the flow pins the rate."""
    rng = np.random.default_rng(11)
    out = _fly(lambda t: 0.5 - 0.1 * math.sin(0.6 * math.pi * t), 8.0, rng)
    assert _rms(out, 1.5) < 0.095


def test_no_rate_until_the_readings_fix_it():
    k = cl.ClosingSpeed()
    assert math.isnan(k.rate_m_s())
    feed_closing(k, None, None)                                   # no sonar message yet
    feed_closing(k, SimpleNamespace(time_boot_ms=200, min_distance=15, max_distance=645,
                                    current_distance=0), None)    # out of range: not a reading
    assert k.k is None and math.isnan(k.rate_m_s())
    feed_closing(k, _reading(0.25, 0.5), None)
    assert math.isnan(k.rate_m_s())                               # one reading: no rate
    for n in range(6, 30):
        feed_closing(k, _reading(n * 0.05, 0.5), None)
        feed_closing(k, _reading(n * 0.05, 0.5), None)            # the same reading again: once
    assert k.rate_m_s() == pytest.approx(0.0, abs=0.01)
    assert k.k.t_s == pytest.approx(29 * 0.05)


def test_bridge_takes_the_vertical_flow_from_the_sonar_rate():
    # Last valid flow at 0.6 m closing at 0.3 m/s; now 0.4 m closing at only 0.05 m/s (the
    # landing law slowed it): the rescaled estimate would say 0.75 1/s, the sonar 0.125.
    last = (np.array([0.1, 0.0, 0.5]), 10.0, 0.6)
    b = bridge(last, 10.5, 0.4, -0.05)
    assert b.w_ned[2] == pytest.approx(0.05 / 0.4, rel=1e-12)
    assert bridge(last, 10.5, 0.4).w_ned[2] == pytest.approx(0.5 * 0.6 / 0.4, rel=1e-12)
    assert bridge(last, 10.5, 0.4, math.nan).w_ned[2] == pytest.approx(0.75, rel=1e-12)


def test_a_deck_edge_passing_below_restarts_the_filter():
    # Over the deck at 0.4 m, then past its edge: the range jumps to the floor, 0.3 m
    # further (the vehicle did not climb).  No rate of +0.5 m/s comes of it: the jump is
    # gated, the filter starts again on the floor, and its rate is unknown until fixed.
    out = _fly(lambda t: 0.4 if t < 1.0 else 0.7, 3.0)
    around = [r for t, r, _ in out if 1.0 <= t <= 1.3]
    assert all(math.isnan(r) or abs(r) < 0.05 for r in around)
    assert any(math.isnan(r) for r in around)                     # restarted: unknown a while
    assert out[-1][1] == pytest.approx(0.0, abs=0.01)
