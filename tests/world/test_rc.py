"""PPM receiver: stick -> microseconds per thesis 3.2.1, clamping, jitter, bad input."""
import numpy as np
import pytest

from firmware_sim.hal import RC_CHANNELS
from firmware_sim.world.sensors import RcReceiver

from .sensor_truth import default_config, with_

DEFAULT = default_config().rc
EXACT = with_(DEFAULT, jitter_us=0)
ROLL, PITCH, THROTTLE, YAW = range(4)


def frame(sticks, cfg=EXACT, seed=0):
    return RcReceiver(cfg, np.random.default_rng(seed)).frame(1234, sticks).channels_us


def test_thesis_transmitter_range_1100_to_1900():
    """The shipped config: throttle 0 -> 1100, 1 -> 1900; roll centred -> 1500."""
    rc = RcReceiver(DEFAULT, np.random.default_rng(1))
    j = DEFAULT.jitter_us
    low = rc.frame(0, (0.0, 0.0, 0.0, 0.0)).channels_us
    high = rc.frame(20_000, (0.0, 0.0, 1.0, 0.0)).channels_us
    assert abs(low[THROTTLE] - 1100) <= j and abs(high[THROTTLE] - 1900) <= j
    assert abs(low[ROLL] - 1500) <= j


def test_maps_to_each_channels_own_end_points():
    c = EXACT
    assert frame((0.0, 0.0, 0.0, 0.0))[:4] == (c.centre_us[0], c.centre_us[1], c.min_us[2],
                                               c.centre_us[3])
    assert frame((1.0, 1.0, 1.0, 1.0))[:4] == tuple(c.max_us[:4])
    assert frame((-1.0, -1.0, 0.0, -1.0))[:4] == (c.min_us[0], c.min_us[1], c.min_us[2],
                                                  c.min_us[3])
    half = frame((0.5, -0.5, 0.5, 0.25))
    assert half[ROLL] == round(c.centre_us[0] + 0.5 * (c.max_us[0] - c.centre_us[0]))
    assert half[PITCH] == round(c.centre_us[1] - 0.5 * (c.centre_us[1] - c.min_us[1]))
    assert half[THROTTLE] == round(c.min_us[2] + 0.5 * (c.max_us[2] - c.min_us[2]))
    assert half[YAW] == round(c.centre_us[3] + 0.25 * (c.max_us[3] - c.centre_us[3]))


def test_eight_channels_and_missing_aux_read_minimum():
    out = frame((0.0, 0.0, 0.5, 0.0))
    assert len(out) == RC_CHANNELS
    assert out[4:] == tuple(EXACT.min_us[4:])
    assert frame((0, 0, 0, 0, 1.0))[4] == EXACT.max_us[4]
    assert frame((0, 0, 0, 0, 0.0, 0, 0, 0))[4] == EXACT.centre_us[4]


def test_clamps_out_of_range_sticks():
    assert frame((3.0, -7.0, 1.5, float("inf")))[:4] == (EXACT.max_us[0], EXACT.min_us[1],
                                                         EXACT.max_us[2], EXACT.max_us[3])
    assert frame((0.0, 0.0, -0.3, 0.0))[THROTTLE] == EXACT.min_us[2]


def test_nan_stick_is_refused_with_its_name():
    rc = RcReceiver(EXACT, np.random.default_rng(0))
    with pytest.raises(ValueError, match="NaN in throttle"):
        rc.frame(0, (0.0, 0.0, float("nan"), 0.0))
    with pytest.raises(ValueError, match="4 to 8 values"):
        rc.frame(0, (0.0, 0.0, 0.5))
    with pytest.raises(ValueError, match="4 to 8 values"):
        rc.frame(0, [0.0] * 9)


def test_jitter_is_bounded_reproducible_and_present():
    sticks = (0.1, -0.2, 0.4, 0.0, 0.5)
    exact = np.array(frame(sticks))
    rc, rc_same, rc_other = (RcReceiver(DEFAULT, np.random.default_rng(s)) for s in (5, 5, 6))
    a = np.array([rc.frame(k * 20_000, sticks).channels_us for k in range(300)])
    b = np.array([rc_same.frame(k * 20_000, sticks).channels_us for k in range(300)])
    c = np.array([rc_other.frame(k * 20_000, sticks).channels_us for k in range(300)])
    dev = a - exact
    assert np.abs(dev).max() == DEFAULT.jitter_us
    assert abs(dev.mean()) < 0.1
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_frame_carries_its_time():
    assert RcReceiver(EXACT, np.random.default_rng(0)).frame(987_654, (0, 0, 0, 0)).t_us == 987_654
