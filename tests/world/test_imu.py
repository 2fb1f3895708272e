"""MPU6000 model against the datasheet, the Butterworth closed form and statistics."""
import math

import numpy as np
import pytest
from scipy import signal

from firmware_sim.hal import (ACCEL_LSB_PER_M_S2, GYRO_LSB_PER_RAD_S, INT16_MAX, INT16_MIN,
                              accel_to_m_s2, gyro_to_rad_s)
from firmware_sim.world.sensors import Imu
from firmware_sim.world.sensors.imu import butterworth2_lowpass

from .sensor_truth import G, RATE_HZ, default_config, run_ticks, truth_block, with_

DEFAULT = default_config().imu
# No noise, no bias, no vibration: the deterministic part of the chain.
QUIET = with_(DEFAULT, gyro_noise_density_rad_s_rthz=0.0, accel_noise_density_m_s2_rthz=0.0,
              gyro_bias_init_std_rad_s=0.0, accel_bias_init_std_m_s2=0.0,
              gyro_bias_walk_rad_s_rts=0.0, accel_bias_walk_m_s2_rts=0.0)
OUTPUT_RATE_HZ = RATE_HZ / DEFAULT.output_divider


def arrays(samples):
    t_us = np.array([s.t_us for s in samples])
    gyro = gyro_to_rad_s([s.gyro_lsb for s in samples])
    accel = accel_to_m_s2([s.accel_lsb for s in samples])
    return t_us, gyro, accel


def butter_gain(cutoff_hz, f_hz):
    """|H| of scipy's own 2nd-order Butterworth design: an independent oracle."""
    b, a = signal.butter(2, cutoff_hz, fs=RATE_HZ)
    _, h = signal.freqz(b, a, worN=[f_hz], fs=RATE_HZ)
    return abs(h[0])


def test_two_samples_per_tick_at_200_hz():
    imu = Imu(DEFAULT, np.random.default_rng(0))
    per_tick = [len(imu.sample(truth_block(k))) for k in range(20)]
    assert per_tick == [2] * 20
    t_us, _, _ = arrays(run_ticks(imu.sample, 10, first_tick=20))
    assert np.all(np.diff(t_us) == 5000)           # 200 Hz
    assert t_us[0] == 205_000 and t_us[-1] == 300_000  # end of the 5th and 10th ms


def test_butterworth_coefficients_match_scipy():
    for fc in (42.0, 44.0, 100.0):
        b, a = butterworth2_lowpass(fc, RATE_HZ)
        b_ref, a_ref = signal.butter(2, fc, fs=RATE_HZ)
        np.testing.assert_allclose(b, b_ref, rtol=1e-12)
        np.testing.assert_allclose(a, a_ref, rtol=1e-12, atol=1e-15)


def test_level_at_rest_reads_gravity_and_bias():
    cfg = with_(DEFAULT, accel_bias_init_std_m_s2=0.0, gyro_bias_walk_rad_s_rts=0.0,
                accel_bias_walk_m_s2_rts=0.0)
    imu = Imu(cfg, np.random.default_rng(1))
    _, gyro, accel = arrays(run_ticks(imu.sample, 500))
    n = len(gyro)
    acc_sigma = cfg.accel_noise_density_m_s2_rthz * math.sqrt(1.2 * cfg.dlpf_accel_hz)
    gyro_sigma = cfg.gyro_noise_density_rad_s_rthz * math.sqrt(1.2 * cfg.dlpf_gyro_hz)
    half_lsb_a, half_lsb_g = 0.5 / ACCEL_LSB_PER_M_S2, 0.5 / GYRO_LSB_PER_RAD_S
    np.testing.assert_allclose(accel.mean(axis=0), [0.0, 0.0, -G],
                               atol=5 * acc_sigma / math.sqrt(n) + half_lsb_a)
    assert np.linalg.norm(imu.gyro_bias_rad_s) > 0.0  # a turn-on bias was drawn
    np.testing.assert_allclose(gyro.mean(axis=0), imu.gyro_bias_rad_s,
                               atol=5 * gyro_sigma / math.sqrt(n) + half_lsb_g)


def test_saturates_at_int16_limits():
    imu = Imu(QUIET, np.random.default_rng(2))
    over = run_ticks(imu.sample, 10, omega_rad_s=(30.0, -30.0, 17.0),  # 1719 and 974 deg/s
                     specific_force_m_s2=(50.0, -50.0, 30.0))          # 5.1 g and 3.06 g
    for s in over:
        assert s.gyro_lsb[:2] == (INT16_MAX, INT16_MIN)
        assert s.accel_lsb[:2] == (INT16_MAX, INT16_MIN)
        # within range: the plain scale factor, not clipped
        assert abs(s.gyro_lsb[2] - 17.0 * GYRO_LSB_PER_RAD_S) <= 0.5 + 1e-6
        assert abs(s.accel_lsb[2] - 30.0 * ACCEL_LSB_PER_M_S2) <= 0.5 + 1e-6


def test_white_noise_matches_density_times_root_bandwidth():
    imu = Imu(with_(QUIET, gyro_noise_density_rad_s_rthz=DEFAULT.gyro_noise_density_rad_s_rthz,
                    accel_noise_density_m_s2_rthz=DEFAULT.accel_noise_density_m_s2_rthz),
              np.random.default_rng(3))
    _, gyro, accel = arrays(run_ticks(imu.sample, 1500))
    # Noise-equivalent bandwidth of an n-th order Butterworth: f_c (pi/2n) / sin(pi/2n).
    enbw = lambda fc: fc * (math.pi / 4) / math.sin(math.pi / 4)  # noqa: E731
    quant = lambda lsb: 1.0 / (12.0 * lsb ** 2)  # noqa: E731  (uniform rounding error)
    want_g = math.sqrt(DEFAULT.gyro_noise_density_rad_s_rthz ** 2 * enbw(DEFAULT.dlpf_gyro_hz)
                       + quant(GYRO_LSB_PER_RAD_S))
    want_a = math.sqrt(DEFAULT.accel_noise_density_m_s2_rthz ** 2 * enbw(DEFAULT.dlpf_accel_hz)
                       + quant(ACCEL_LSB_PER_M_S2))
    np.testing.assert_allclose(gyro.std(axis=0), want_g, rtol=0.15)
    np.testing.assert_allclose(accel.std(axis=0), want_a, rtol=0.15)


@pytest.mark.parametrize("f_hz", [60.0, 90.0, 150.0])
def test_dlpf_attenuates_one_rotor_vibration_as_butterworth(f_hz):
    """One rotor at f: once-per-rev amplitude T k w^2 times |H(f)| of a 2nd-order filter."""
    k_a, k_g, r_bp = 2.5e-5, 3.0e-6, 0.5
    cfg = with_(QUIET, mount="foam", accel_vibration_m_s2_per_rad2_s2=k_a,
                gyro_vibration_rad_s_per_rad2_s2=k_g, accel_blade_pass_ratio=r_bp)
    w = 2 * math.pi * f_hz
    imu = Imu(cfg, np.random.default_rng(4))
    run_ticks(imu.sample, 10, rotor_rad_s=(w, 0.0, 0.0, 0.0))  # let the filter settle
    _, gyro, accel = arrays(run_ticks(imu.sample, 200, first_tick=10,
                                      rotor_rad_s=(w, 0.0, 0.0, 0.0)))
    amp_a = cfg.foam_transmissibility * k_a * w ** 2
    amp_g = cfg.foam_transmissibility * k_g * w ** 2
    rms = lambda x: np.sqrt(np.mean(x ** 2))  # noqa: E731  (400 samples: whole alias periods)
    want_a = amp_a * butter_gain(cfg.dlpf_accel_hz, f_hz) / math.sqrt(2)
    want_g = amp_g * butter_gain(cfg.dlpf_gyro_hz, f_hz) / math.sqrt(2)
    np.testing.assert_allclose(rms(accel[:, 0]), want_a, rtol=0.01)
    np.testing.assert_allclose(rms(accel[:, 1]), want_a, rtol=0.01)
    np.testing.assert_allclose(rms(gyro[:, 0]), want_g, rtol=0.01)
    np.testing.assert_allclose(rms(gyro[:, 1]), want_g, rtol=0.01)
    if f_hz % 50:  # 2f a multiple of 100 Hz would alias onto DC/Nyquist of the 200 Hz output
        want_z = r_bp * amp_a * butter_gain(cfg.dlpf_accel_hz, 2 * f_hz) / math.sqrt(2)
        np.testing.assert_allclose(rms(accel[:, 2] + G), want_z, rtol=0.02)
    assert np.all(gyro[:, 2] == 0.0)


def vibration_rms(cfg, rotor_rad_s, seed=5):
    imu = Imu(cfg, np.random.default_rng(seed))
    run_ticks(imu.sample, 10, rotor_rad_s=rotor_rad_s)
    _, gyro, accel = arrays(run_ticks(imu.sample, 100, first_tick=10, rotor_rad_s=rotor_rad_s))
    accel[:, 2] += G
    return np.sqrt(np.mean(accel ** 2)), np.sqrt(np.mean(gyro ** 2))


def test_gel_passes_the_configured_fraction_of_foam_vibration():
    hover = (566.0, 570.0, 560.0, 575.0)
    foam = vibration_rms(with_(QUIET, mount="foam"), hover)
    gel = vibration_rms(with_(QUIET, mount="gel"), hover)
    ratio = DEFAULT.gel_transmissibility / DEFAULT.foam_transmissibility
    np.testing.assert_allclose(np.array(gel) / np.array(foam), ratio, rtol=0.01)


def test_vibration_grows_with_rotor_speed():
    # Through the DLPF: k w^2 outgrows the 2nd-order roll-off only up to ~70 Hz;
    # above it the two cancel (|H| ~ (f_c/f)^2), which is what the real filter does.
    cfg = with_(QUIET, mount="foam")
    speeds = [0.0, 150.0, 300.0, 450.0]
    accel_rms = [vibration_rms(cfg, (w, 1.01 * w, 0.99 * w, 1.02 * w))[0] for w in speeds]
    assert accel_rms[0] < 1.0 / ACCEL_LSB_PER_M_S2  # rotors stopped: only rounding of g
    assert all(b > a for a, b in zip(accel_rms, accel_rms[1:]))
    # Before the filter (a 400 Hz "DLPF off"), amplitude ~ w^2: doubling w quadruples it.
    wide = with_(cfg, dlpf_accel_hz=400.0, dlpf_gyro_hz=400.0)
    slow, fast = vibration_rms(wide, (300.0,) * 4), vibration_rms(wide, (600.0,) * 4)
    np.testing.assert_allclose(np.array(fast) / np.array(slow), 4.0, rtol=0.03)


def test_unfiltered_vibration_is_plausible_for_thesis_fig_5_8():
    """Half throttle on foam: a few m/s^2 peak without the DLPF; gel several times less."""
    wide = with_(QUIET, dlpf_accel_hz=400.0, dlpf_gyro_hz=400.0)  # "DLPF off"
    hover = (560.0, 566.0, 571.0, 563.0)
    peaks = {}
    for mount in ("foam", "gel"):
        imu = Imu(with_(wide, mount=mount), np.random.default_rng(6))
        _, _, accel = arrays(run_ticks(imu.sample, 100, rotor_rad_s=hover))
        accel[:, 2] += G
        peaks[mount] = np.abs(accel).max()
    assert 1.0 < peaks["foam"] < 10.0
    assert peaks["gel"] < peaks["foam"] / 3.0


def test_bias_random_walk_spreads_as_root_time():
    cfg = with_(QUIET, gyro_bias_walk_rad_s_rts=1e-3, accel_bias_walk_m_s2_rts=1e-2)
    biases = []
    for seed in range(200):
        imu = Imu(cfg, np.random.default_rng(seed))
        run_ticks(imu.sample, 100)  # 1 s
        biases.append(np.concatenate([imu.gyro_bias_rad_s, imu.accel_bias_m_s2]))
    spread = np.std(biases, axis=0)
    np.testing.assert_allclose(spread[:3], 1e-3 * math.sqrt(1.0), rtol=0.2)
    np.testing.assert_allclose(spread[3:], 1e-2 * math.sqrt(1.0), rtol=0.2)


def test_same_seed_same_samples_different_seed_differs():
    hover = (566.0,) * 4
    a = run_ticks(Imu(DEFAULT, np.random.default_rng(7)).sample, 50, rotor_rad_s=hover)
    b = run_ticks(Imu(DEFAULT, np.random.default_rng(7)).sample, 50, rotor_rad_s=hover)
    c = run_ticks(Imu(DEFAULT, np.random.default_rng(8)).sample, 50, rotor_rad_s=hover)
    assert a == b
    assert a != c
