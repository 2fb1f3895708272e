"""HMC5883L model and the (3.1)-(3.2) distortion math, against closed forms and scipy."""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from firmware_sim.hal import MAG_LSB_PER_GAUSS, MAG_OVERFLOW, mag_to_gauss
from firmware_sim.world.sensors import Magnetometer
from flightmath import quaternion
from flightmath.magnetometer_model import (THUNDER_BAY_FIELD_NED_GAUSS, correct, distort,
                                           soft_iron_matrix)

from .sensor_truth import default_config, run_ticks, with_

DEFAULT = default_config().mag
M_I = np.array(THUNDER_BAY_FIELD_NED_GAUSS)
NOISELESS = with_(DEFAULT, noise_std_gauss=0.0)
IDEAL = with_(NOISELESS, scale_e=(1.0, 1.0, 1.0), misalignment_rho_rad=(0.0, 0.0, 0.0),
              offset_xi_gauss=(0.0, 0.0, 0.0))
LSB_G = 1.0 / MAG_LSB_PER_GAUSS
TABLE_3_3_K = soft_iron_matrix((0.7755, 0.7583, 0.6833), (-0.0421, 0.0078, -0.0464))
TABLE_3_3_B = np.array([0.0952, 0.0045, 0.0854])


def readings_gauss(mag, n_ticks=10, **state):
    samples = run_ticks(mag.sample, n_ticks, **state)
    return mag_to_gauss([s.mag_lsb for s in samples]), samples


def test_soft_iron_matrix_closed_form():
    np.testing.assert_array_equal(soft_iron_matrix((1, 1, 1), (0, 0, 0)), np.eye(3))
    k = TABLE_3_3_K
    assert k[0, 1] == k[0, 2] == k[1, 2] == 0.0  # lower triangular
    # Each row's norm is its E_k: rho only tilts the axis.
    np.testing.assert_allclose(np.linalg.norm(k, axis=1), [0.7755, 0.7583, 0.6833], rtol=1e-12)
    np.testing.assert_allclose(np.linalg.det(k), 0.7755 * 0.7583 * 0.6833 * math.cos(-0.0421)
                               * math.cos(0.0078) * math.cos(-0.0464), rtol=1e-12)


def test_correct_inverts_distort():
    m = np.random.default_rng(0).normal(size=(50, 3))
    np.testing.assert_allclose(correct(distort(m, TABLE_3_3_K, TABLE_3_3_B), TABLE_3_3_K,
                                       TABLE_3_3_B), m, atol=1e-12)
    np.testing.assert_allclose(correct(distort(M_I, TABLE_3_3_K, TABLE_3_3_B), TABLE_3_3_K,
                                       TABLE_3_3_B), M_I, atol=1e-12)


def test_level_noiseless_reading_is_distorted_earth_field_and_corrects_back():
    mag = Magnetometer(NOISELESS, np.random.default_rng(1))
    got, _ = readings_gauss(mag)
    np.testing.assert_allclose(got, np.tile(distort(M_I, TABLE_3_3_K, TABLE_3_3_B), (5, 1)),
                               atol=0.5 * LSB_G + 1e-12)
    np.testing.assert_allclose(correct(got, TABLE_3_3_K, TABLE_3_3_B), np.tile(M_I, (5, 1)),
                               atol=2.0 * LSB_G)


def test_rotated_body_field_matches_scipy_rotation():
    rng = np.random.default_rng(2)
    for _ in range(5):
        roll, pitch, yaw = rng.uniform(-3.1, 3.1), rng.uniform(-1.4, 1.4), rng.uniform(-3.1, 3.1)
        q = quaternion.from_euler(roll, pitch, yaw)
        want = Rotation.from_euler("ZYX", [yaw, pitch, roll]).inv().apply(M_I)
        got, _ = readings_gauss(Magnetometer(IDEAL, rng), n_ticks=1, q=q)
        np.testing.assert_allclose(got[0], want, atol=0.5 * LSB_G + 1e-12)


def test_raw_magnitude_is_scaled_by_the_soft_iron_factor():
    cfg = with_(IDEAL, scale_e=(0.8, 0.8, 0.8))
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = quaternion.from_euler(*rng.uniform(-1.0, 1.0, 3))
        got, _ = readings_gauss(Magnetometer(cfg, rng), n_ticks=1, q=q)
        np.testing.assert_allclose(np.linalg.norm(got[0]), 0.8 * np.linalg.norm(M_I),
                                   atol=LSB_G)


def test_axis_beyond_adc_range_reads_overflow():
    mag = Magnetometer(IDEAL, np.random.default_rng(4))
    mag.set_disturbance((2.5 - M_I[0], 0.0, 0.0))  # 2.5 G on x: past the 2047-count ADC
    _, samples = readings_gauss(mag, n_ticks=2)
    x, y, z = samples[0].mag_lsb
    assert x == MAG_OVERFLOW
    assert abs(y - M_I[1] * MAG_LSB_PER_GAUSS) <= 0.5 and abs(z - M_I[2] * MAG_LSB_PER_GAUSS) <= 0.5
    mag.set_disturbance((-2.5 - M_I[0], 0.0, 0.0))
    assert readings_gauss(mag, n_ticks=2, first_tick=2)[1][0].mag_lsb[0] == MAG_OVERFLOW
    # 1.2 G: inside the +-1.3 Ga range, read linearly.
    mag.set_disturbance((1.2 - M_I[0], 0.0, 0.0))
    got, _ = readings_gauss(mag, n_ticks=2, first_tick=4)
    assert abs(got[0, 0] - 1.2) <= 0.5 * LSB_G + 1e-12


def test_body_disturbance_passes_through_the_vehicle_iron():
    d = np.array([0.3, 0.0, 0.0])
    clean, _ = readings_gauss(Magnetometer(NOISELESS, np.random.default_rng(5)))
    mag = Magnetometer(NOISELESS, np.random.default_rng(5))
    mag.set_disturbance(d)
    np.testing.assert_allclose(mag.disturbance_gauss_body, d)
    disturbed, _ = readings_gauss(mag)
    np.testing.assert_allclose(disturbed - clean, np.tile(TABLE_3_3_K @ d, (5, 1)), atol=LSB_G)
    mag.set_disturbance((0.0, 0.0, 0.0))
    np.testing.assert_allclose(readings_gauss(mag, first_tick=10)[0], clean, atol=0)
    with pytest.raises(ValueError, match="disturbance"):
        mag.set_disturbance((0.1, float("nan"), 0.0))


def readings_from(mag, **state):
    return readings_gauss(mag, **state)[0]


def test_motor_current_field_grows_as_cube_of_rotor_speed():
    rotor = np.array([566.0, 570.0, 560.0, 575.0])
    cfg = IDEAL
    off = readings_from(Magnetometer(cfg, np.random.default_rng(6)))
    on = readings_from(Magnetometer(cfg, np.random.default_rng(6)), rotor_rad_s=rotor)
    current_a = cfg.current_at_ref_a * np.mean((rotor / cfg.current_ref_omega_rad_s) ** 3)
    assert 5.0 < current_a < 15.0  # a 1.2 kg quad hovers on ~100 W at 11.1 V
    want = current_a * np.array(cfg.current_field_gauss_per_a)
    np.testing.assert_allclose(on - off, np.tile(want, (5, 1)), atol=LSB_G)


def test_output_rate_is_50_hz():
    _, samples = readings_gauss(Magnetometer(DEFAULT, np.random.default_rng(7)), n_ticks=100)
    t_us = np.array([s.t_us for s in samples])
    assert len(samples) == 50
    assert np.all(np.diff(t_us) == 20_000)


def test_noise_std_is_two_milligauss():
    got, _ = readings_gauss(Magnetometer(with_(IDEAL, noise_std_gauss=0.002),
                                         np.random.default_rng(8)), n_ticks=1200)
    want = math.sqrt(0.002 ** 2 + LSB_G ** 2 / 12.0)
    np.testing.assert_allclose(got.std(axis=0), want, rtol=0.12)
    np.testing.assert_allclose(got.mean(axis=0), M_I, atol=4 * want / math.sqrt(len(got)) + 1e-4)


def test_same_seed_same_readings():
    a = run_ticks(Magnetometer(DEFAULT, np.random.default_rng(9)).sample, 40)
    b = run_ticks(Magnetometer(DEFAULT, np.random.default_rng(9)).sample, 40)
    c = run_ticks(Magnetometer(DEFAULT, np.random.default_rng(10)).sample, 40)
    assert a == b and a != c


def test_rejects_bad_reference_field():
    with pytest.raises(ValueError, match="field_ned_gauss"):
        Magnetometer(DEFAULT, np.random.default_rng(0), field_ned_gauss=(0.1, 0.2))
