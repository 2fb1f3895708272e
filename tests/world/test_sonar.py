"""Maxbotix EZ0 model: whole inches, 6-254 in clamps, ~20 Hz, beam geometry."""
import math

import numpy as np

from firmware_sim.hal import INCH_M, SONAR_MAX_IN, SONAR_MIN_IN
from firmware_sim.world.sensors import Sonar
from flightmath import quaternion

from .sensor_truth import default_config, run_ticks, with_

DEFAULT = default_config().sonar
NOISELESS = with_(DEFAULT, noise_std_m=0.0)


def inches(cfg, n_ticks=20, seed=0, **state):
    return [s.range_in for s in run_ticks(Sonar(cfg, np.random.default_rng(seed)).sample,
                                          n_ticks, **state)]


def test_reads_the_surface_below_in_whole_inches():
    for range_m in (0.5, 1.0, 2.0, 3.3):
        want = math.floor(range_m / INCH_M + 0.5)
        assert set(inches(NOISELESS, range_m=range_m)) == {want}


def test_noise_is_about_one_inch_rms():
    got = np.array(inches(DEFAULT, n_ticks=4000, range_m=1.0))
    assert len(got) > 700 and got.dtype.kind == "i"
    true_in = 1.0 / INCH_M
    want_std = math.sqrt((DEFAULT.noise_std_m / INCH_M) ** 2 + 1.0 / 12.0)
    assert abs(got.mean() - true_in) < 4 * want_std / math.sqrt(len(got))
    np.testing.assert_allclose(got.std(), want_std, rtol=0.12)


def test_closer_than_six_inches_reads_six():
    assert set(inches(DEFAULT, n_ticks=200, range_m=0.10)) == {SONAR_MIN_IN}  # 3.9 in
    assert set(inches(DEFAULT, n_ticks=200, range_m=0.0)) == {SONAR_MIN_IN}


def test_beyond_range_or_no_surface_reads_254():
    assert set(inches(DEFAULT, n_ticks=200, range_m=7.0)) == {SONAR_MAX_IN}  # 275.6 in
    assert set(inches(DEFAULT, n_ticks=50, range_m=math.inf)) == {SONAR_MAX_IN}
    upside_down = quaternion.from_euler(math.pi, 0.0, 0.0)
    assert set(inches(DEFAULT, n_ticks=50, range_m=1.0, q=upside_down)) == {SONAR_MAX_IN}


def test_about_20_hz():
    samples = run_ticks(Sonar(DEFAULT, np.random.default_rng(1)).sample, 100)  # 1 s
    t_us = np.array([s.t_us for s in samples])
    assert np.all(np.diff(t_us) == round(DEFAULT.period_s * 1e6))
    assert 19 <= len(samples) <= 21


def test_tilted_sonar_sees_nearest_point_in_its_beam():
    beta = 0.35
    cfg = with_(NOISELESS, beam_half_angle_rad=beta)
    h = 1.5  # perpendicular height over a level floor
    for tilt in (0.0, 0.2, 0.6):
        q = quaternion.from_euler(tilt, 0.0, 0.0)
        along_axis = h / math.cos(tilt)  # what truth.range_down_m holds
        nearest = h / math.cos(max(0.0, tilt - beta))
        got = inches(cfg, n_ticks=10, range_m=along_axis, q=q)
        assert set(got) == {math.floor(nearest / INCH_M + 0.5)}
    # With a zero beam it reads along its axis.
    q = quaternion.from_euler(0.0, 0.3, 0.0)
    got = inches(with_(cfg, beam_half_angle_rad=0.0), n_ticks=10, range_m=2.0, q=q)
    assert set(got) == {math.floor(2.0 / INCH_M + 0.5)}


def test_same_seed_same_readings():
    a = inches(DEFAULT, n_ticks=100, seed=3, range_m=1.2)
    assert a == inches(DEFAULT, n_ticks=100, seed=3, range_m=1.2)
    assert a != inches(DEFAULT, n_ticks=100, seed=4, range_m=1.2)
