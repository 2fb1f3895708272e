"""Conditioned observer (4.2)-(4.7) and standard filter (4.1) on synthetic data."""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from firmware_sim.firmware.observer import (ConditionedGains, Observer, ObserverParams, ObserverState)
from firmware_sim.firmware.observer_conditioned import bias_bound

from .synthetic_imu import M_I, heading_error_deg, make_record, tilt_error_deg


def run(kind, rec, q0, dt=0.01):
    obs = Observer(ObserverParams(kind=kind), M_I)
    state = ObserverState(q=np.asarray(q0, float), bias_rad_s=np.zeros(3))
    qs, bs = [], []
    for k in range(len(rec.t)):
        state = obs.step(state, rec.gyro[k], rec.accel[k], rec.mag[k], dt)
        qs.append(state.q)
        bs.append(state.bias_rad_s)
    return np.array(qs), np.array(bs)


def tilt_errors(qs, rec):
    return np.array([tilt_error_deg(qs[k], rec.truth[k]) for k in range(len(qs))])


def test_conditioned_converges_from_90_deg_error_within_10_s():
    rec = make_record(seconds=20.0, seed=1)
    q0 = Rotation.from_euler("x", 90, degrees=True).as_quat(scalar_first=True)
    qs, bs = run("conditioned", rec, q0)
    tilt = tilt_errors(qs, rec)
    assert tilt[0] > 85.0
    assert tilt[rec.t >= 10.0].max() < 1.0
    assert heading_error_deg(qs[-1], rec.truth[-1]) < 3.0
    g = ConditionedGains()
    assert np.linalg.norm(bs, axis=1).max() <= bias_bound(g.k3, g.k4, g.kb, g.delta)


def test_magnetic_disturbance_leaves_conditioned_roll_pitch_alone():
    """0.3 G added for 5 s: conditioned tilt error stays < 0.5 deg, standard's grows.

    The gyro bias is the residual after a boot-time gyro calibration (a few
    mrad/s).  Until the slow bias loop (k3) has learned it, that residual alone
    tilts the estimate by about |b~|/k1, so the disturbance comes after 60 s.
    The same data without the disturbance separates its effect from noise.
    """
    on = (60.0, 65.0)
    disturb = lambda t: np.array([0.3, 0.0, 0.0]) if on[0] <= t < on[1] else np.zeros(3)  # noqa: E731
    # Accelerometer noise as on the gel mount after the 42 Hz DLPF (thesis 5.2.1).
    kw = dict(seconds=70.0, seed=2, bias=(0.004, -0.005, 0.003), accel_noise=0.15)
    rec = make_record(disturbance=disturb, **kw)
    clean = make_record(**kw)
    window = (rec.t >= on[0]) & (rec.t < on[1] + 1.0)
    q0 = rec.truth[0].as_quat(scalar_first=True)
    qc, bc = run("conditioned", rec, q0)
    qs, _ = run("standard", rec, q0)
    qc_clean, _ = run("conditioned", clean, q0)
    cond = tilt_errors(qc, rec)[window].max()
    std = tilt_errors(qs, rec)[window].max()
    before_std = tilt_errors(qs, rec)[(rec.t >= 50.0) & (rec.t < 60.0)].max()
    caused = max(tilt_error_deg(qc[k], Rotation.from_quat(qc_clean[k], scalar_first=True))
                 for k in np.flatnonzero(window))
    print(f"max tilt error during 0.3 G disturbance: conditioned {cond:.3f} deg "
          f"(of which the disturbance {caused:.3f} deg), standard {std:.3f} deg "
          f"(before: {before_std:.3f} deg)")
    assert cond < 0.5
    assert caused < 0.2
    assert std > 2.0 * before_std and std > 2.0
    g = ConditionedGains()
    assert np.linalg.norm(bc, axis=1).max() <= bias_bound(g.k3, g.k4, g.kb, g.delta)


def test_bias_is_bounded_even_for_wild_inputs():
    """Property 5 for any input: huge gyro bias, accel spikes, 2 G disturbances."""
    rng = np.random.default_rng(3)
    obs = Observer(ObserverParams(), M_I)
    g = ConditionedGains()
    bound = bias_bound(g.k3, g.k4, g.kb, g.delta)
    state = ObserverState()
    for _ in range(5000):
        state = obs.step(state, rng.normal(0, 3, 3), rng.normal(0, 30, 3), rng.normal(0, 2, 3), 0.01)
        assert np.linalg.norm(state.bias_rad_s) <= bound + 1e-12


def test_bias_estimate_converges_to_gyro_bias():
    bias = np.array([0.012, -0.008, 0.005])   # inside Delta = 0.02
    rec = make_record(seconds=120.0, seed=4, bias=bias, accel_noise=0.1, motion=0.5)
    q0 = rec.truth[0].as_quat(scalar_first=True)
    _, bs = run("conditioned", rec, q0)
    np.testing.assert_allclose(bs[-2000:].mean(axis=0), bias, atol=2e-3)


@pytest.mark.parametrize("dt", [0.002, 0.01, 0.05, 0.2])
def test_pure_gyro_integration_is_exact_for_any_dt(dt):
    """Gains zero: the update is the exact exponential of the rate (4.5)-(4.6)."""
    params = ObserverParams(conditioned=ConditionedGains(k1=1e-300, k2=0.0, k3=0.0, k4=0.0))
    obs = Observer(params, M_I)
    omega = np.array([0.4, -0.9, 1.3])
    state = ObserverState()
    n = int(round(2.0 / dt))
    for _ in range(n):
        state = obs.step(state, omega, [0, 0, -9.81], M_I, dt)
    expected = Rotation.from_rotvec(omega * n * dt)
    assert heading_error_deg(state.q, expected) < 1e-7


def test_standard_filter_also_converges():
    rec = make_record(seconds=20.0, seed=5)
    q0 = Rotation.from_euler("y", 60, degrees=True).as_quat(scalar_first=True)
    qs, _ = run("standard", rec, q0)
    assert tilt_errors(qs, rec)[rec.t >= 10.0].max() < 2.0


def test_rejects_reference_without_heading():
    with pytest.raises(ValueError, match="horizontal"):
        Observer(ObserverParams(), [0.0, 0.0, 0.5])
    with pytest.raises(ValueError, match="3 finite"):
        Observer(ObserverParams(), [0.0, math.nan, 0.5])
