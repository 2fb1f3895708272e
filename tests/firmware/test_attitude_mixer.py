"""Attitude law (4.10) and mixer (4.13) inverse, on the full rigid-body model."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_sim import configs
from firmware_sim.firmware.attitude import AttitudeGains, attitude_torque
from firmware_sim.firmware.mixer import Mixer
from firmware_sim.world.dynamics import PhysicsParams, initial_state, param_vector, simulate_tick
from flightmath import quaternion as Q
from flightmath.vehicle import GRAVITY_M_S2, mixer_matrix

N, H = 10, 0.001


@pytest.fixture(scope="module")
def vehicle():
    return configs.load_vehicle()


def fly_attitude(vehicle, q0, q_d, gains, seconds, flip_sign=False, omega0=(0, 0, 0)):
    """Attitude law on true state (thesis simulation 1 setting), through the mixer and rotors."""
    prm = param_vector(vehicle, PhysicsParams(linear_drag_n_s_m=0.0))
    mixer = Mixer(vehicle)
    w_h = vehicle.hover_omega_rad_s
    x = initial_state(position_ned_m=(0, 0, -1000.0), q=q0, omega_body_rad_s=omega0,
                      rotor_omega_rad_s=[w_h] * 4)
    plat = np.zeros((2 * N + 1, 7))
    plat[:, 2] = plat[:, 3] = 1e6
    out, acc = np.empty((N, 17)), np.empty((N, 3))
    log = []
    for k in range(int(seconds * 100)):
        q = -x[6:10] if (flip_sign and k % 2) else x[6:10]
        tau = attitude_torque(q_d, q, x[10:13], np.zeros(3), gains)
        mix = mixer.mix(tau, vehicle.mass_kg * GRAVITY_M_S2)
        x = simulate_tick(x, np.sqrt(mix.omega_sq), prm, plat, N, H, out, acc)
        log.append(x.copy())
    return np.array(log)


def test_thesis_simulation_1_settles_level_within_5_s(vehicle):
    """5.1.1: roll, pitch, yaw = 60, -40, 80 deg, Gamma = 0.4 I, alpha = 2.3 -> level."""
    gains = AttitudeGains(gamma_n_m_s=(0.4, 0.4, 0.4), alpha_n_m=2.3)
    q0 = Q.from_euler(*np.radians([60.0, -40.0, 80.0]))
    log = fly_attitude(vehicle, q0, Q.identity(), gains, 6.0)
    err = np.array([np.linalg.norm(Q.error_vector(Q.identity(), s[6:10])) for s in log])
    t = (np.arange(len(log)) + 1) * 0.01
    settled = t[np.argmax(np.all(np.lib.stride_tricks.sliding_window_view(
        np.append(err, np.zeros(99)) < 0.01, 100), axis=1))]
    assert np.all(err[t >= 5.0] < 0.01)
    assert settled < 5.0
    print(f"simulation 1 settling time (|q~| < 0.01 for good): {settled:.2f} s")


def test_sign_flipped_estimate_gives_identical_flight(vehicle):
    """q and -q are one attitude: flipping the sign every tick changes nothing (no unwinding)."""
    gains = AttitudeGains()
    q0 = Q.from_euler(0.5, -0.3, 2.5)
    a = fly_attitude(vehicle, q0, Q.identity(), gains, 2.0)
    b = fly_attitude(vehicle, q0, Q.identity(), gains, 2.0, flip_sign=True)
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_350_deg_yaw_error_turns_10_deg(vehicle):
    gains = AttitudeGains()
    q0 = Q.from_euler(0.0, 0.0, math.radians(350.0))
    log = fly_attitude(vehicle, q0, Q.identity(), gains, 6.0)
    yaw = np.unwrap([Q.to_euler(s[6:10])[2] for s in log])
    start = math.radians(-10.0)   # 350 deg seen as -10 deg
    assert yaw.min() > start - math.radians(2.0)     # it never went the long way round
    assert abs(yaw[-1]) < math.radians(1.0)


def test_mixer_is_the_inverse_of_m(vehicle):
    m = mixer_matrix(vehicle)
    mixer = Mixer(vehicle)
    np.testing.assert_allclose(m @ mixer.M_inv, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(mixer.M_inv, np.linalg.inv(m), rtol=1e-9, atol=1e-6)


def test_our_mixer_meets_the_demand_where_printed_4_14_does_not(vehicle):
    """The forward model (4.13) is the oracle: the rotor speeds our mixer picks
    give back the demanded torque and thrust, and a pure thrust is shared
    equally (w_i^2 = T/4b).  The thesis's printed (4.14) gives rotor 1 another
    speed for the same demand (the erratum in docs/conventions.md)."""
    b, d, k = vehicle.rotors.thrust_coeff, vehicle.airframe.arm_length_m, vehicle.rotors.torque_coeff
    mixer = Mixer(vehicle)
    T = 12.0
    hover = mixer.mix([0.0, 0.0, 0.0], T)
    np.testing.assert_allclose(hover.omega_sq, T / (4 * b), rtol=1e-12)
    for tau1, tau2, tau3 in ((0.0, 0.0, 0.0), (0.0, 0.3, 0.0), (0.1, -0.2, 0.02)):
        res = mixer.mix([tau1, tau2, tau3], T)
        assert not res.saturated
        np.testing.assert_allclose(mixer_matrix(vehicle) @ res.omega_sq, [tau1, tau2, tau3, T],
                                   rtol=1e-9, atol=1e-9)
        printed_w1_sq = (2 / b * T + 4 / (d * b) * tau2 + 2 / k * tau3) / 9
        assert printed_w1_sq != pytest.approx(res.omega_sq[0], rel=0.01)


@settings(max_examples=300, deadline=None)
@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-1, 1), st.floats(0, 45))
def test_saturation_keeps_roll_pitch_direction(tau1, tau2, tau3, thrust):
    vehicle = configs.load_vehicle()
    mixer = Mixer(vehicle)
    res = mixer.mix([tau1, tau2, tau3], thrust)
    w2_max = vehicle.rotors.omega_max_rad_s ** 2
    assert np.all(res.omega_sq >= 0) and np.all(res.omega_sq <= w2_max * (1 + 1e-12))
    out = mixer.M @ res.omega_sq
    # Roll and pitch come out as demanded times one factor in (0, 1]: direction kept.
    np.testing.assert_allclose(out[:2], res.rp_scale * np.array([tau1, tau2]), atol=1e-9)
    np.testing.assert_allclose(out[2], res.yaw_scale * tau3, atol=1e-9)
    # Roll/pitch are only cut when they alone cannot fit.
    span = 2 * max(abs(tau1), abs(tau2)) / (vehicle.airframe.arm_length_m * vehicle.rotors.thrust_coeff)
    if span <= w2_max * (1 - 1e-9):
        assert res.rp_scale == 1.0


def test_unsaturated_mix_is_exact(vehicle):
    mixer = Mixer(vehicle)
    demand = np.array([0.2, -0.1, 0.05, vehicle.mass_kg * GRAVITY_M_S2])
    res = mixer.mix(demand[:3], demand[3])
    assert not res.saturated
    np.testing.assert_allclose(mixer.M @ res.omega_sq, demand, rtol=1e-12)
