"""Stick mapping, ESC curve, altitude law and clocks against closed forms."""
import math

import numpy as np
import pytest

from firmware_sim import configs
from firmware_sim.firmware.altitude import (AltitudeHoldState, AltitudeParams, HeightEstimate,
                                            altitude_thrust, correct_height, predict_height,
                                            vertical_accel_up)
from firmware_sim.firmware.sticks import (RcCalibration, StabilizeParams, Sticks, stabilize_setpoint,
                                          sticks_from_rc, throttle_thrust)
from flightmath import quaternion as Q
from flightmath.clock import LockstepClock, RealTimeClock
from flightmath.vehicle import GRAVITY_M_S2, omega_from_pwm, pwm_from_omega


def test_esc_curve_4_15_and_its_inverse():
    rotors = configs.load_vehicle().rotors
    np.testing.assert_allclose(omega_from_pwm([1100, 1500, 1900, 2000, 900], rotors),
                               [0.0, 494.0, 988.0, 988.0, 0.0])
    w = np.linspace(0, 988, 50)
    back = omega_from_pwm(pwm_from_omega(w, rotors), rotors)
    assert np.max(np.abs(back - w)) <= 988 / 800 / 2 + 1e-9   # half a microsecond of resolution


def test_sticks_map_through_each_channels_calibration():
    cal = RcCalibration(min_us=(1000, 1100, 1050, 1100), centre_us=(1400, 1500, 1500, 1500),
                        max_us=(2000, 1900, 1950, 1900), deadband=0.0)
    s = sticks_from_rc((1000, 1900, 1950, 1700), cal)
    assert (s.roll, s.pitch, s.throttle, s.yaw) == pytest.approx((-1.0, -1.0, 1.0, 0.5))
    s = sticks_from_rc((1700, 1500, 1050, 1500), cal)
    assert (s.roll, s.pitch, s.throttle, s.yaw) == pytest.approx((0.5, 0.0, 0.0, 0.0))
    assert sticks_from_rc((2500, 500, 2500, 500), cal).roll == 1.0  # beyond the end stops


def test_full_stick_is_20_deg_and_yaw_stick_is_a_rate():
    p = StabilizeParams(max_tilt_deg=20.0, max_yaw_rate_deg_s=90.0)
    q, yaw = stabilize_setpoint(Sticks(roll=1.0, pitch=-1.0, throttle=0.5, yaw=0.0), 0.3, 0.01, p)
    roll, pitch, y = Q.to_euler(q)
    assert math.degrees(roll) == pytest.approx(20.0) and math.degrees(pitch) == pytest.approx(-20.0)
    assert y == pytest.approx(0.3)
    yaw = 0.0
    for _ in range(100):   # one second at full right yaw
        _, yaw = stabilize_setpoint(Sticks(yaw=1.0), yaw, 0.01, p)
    assert math.degrees(yaw) == pytest.approx(90.0)


def test_throttle_linear_in_rotor_speed():
    v = configs.load_vehicle()
    hover = v.hover_omega_rad_s / v.rotors.omega_max_rad_s
    assert throttle_thrust(hover, v.max_collective_thrust_n) == pytest.approx(v.mass_kg * GRAVITY_M_S2)


def test_altitude_law_gives_the_commanded_vertical_acceleration_when_tilted():
    """T R33 / m - g == a_cmd: the derivation h'' = T R33/m - g in NED."""
    params = AltitudeParams(kp_1_s2=4.0, kd_1_s=4.0, ki_1_s3=0.0)
    est = HeightEstimate(height_m=1.0, climb_rate_m_s=0.2, initialised=True)
    r33 = math.cos(0.2) * math.cos(-0.1)
    thrust, _ = altitude_thrust(AltitudeHoldState(), est, 1.5, 0.0, r33, 1.23, 0.01, params)
    a_cmd = 4.0 * 0.5 + 4.0 * (0.0 - 0.2)
    assert thrust * r33 / 1.23 - GRAVITY_M_S2 == pytest.approx(a_cmd)


def test_altitude_integral_is_bounded():
    params = AltitudeParams(ki_1_s3=10.0, integral_limit_m_s2=1.5)
    state, est = AltitudeHoldState(), HeightEstimate(0.0, 0.0, 0.0, True)
    for _ in range(1000):
        _, state = altitude_thrust(state, est, 5.0, 0.0, 1.0, 1.0, 0.01, params)
    assert state.integral_m_s2 == pytest.approx(1.5)


def test_height_filter_tracks_a_climb_and_learns_accel_bias():
    """Sonar at 20 Hz, accelerometer with a 0.3 m/s^2 bias at 100 Hz, true climb 0.5 m/s."""
    params = AltitudeParams(filter_time_constant_s=0.5)
    est = correct_height(HeightEstimate(), 0.2, 0.05, params)
    for k in range(1, 2001):
        t = k * 0.01
        est = predict_height(est, 0.0 + 0.3, 0.01)   # no true acceleration, biased reading
        if k % 5 == 0:
            est = correct_height(est, 0.2 + 0.5 * t, 0.05, params)
    assert est.height_m == pytest.approx(0.2 + 0.5 * 20.0, abs=0.01)
    assert est.climb_rate_m_s == pytest.approx(0.5, abs=0.01)
    assert est.accel_bias_m_s2 == pytest.approx(0.3, abs=0.01)


def test_vertical_acceleration_from_specific_force():
    q = Q.from_euler(0.3, -0.2, 1.0)
    rot = Q.to_matrix(q)
    a_ned = np.array([0.1, -0.2, -0.7])          # climbing at 0.7 m/s^2
    f_body = rot.T @ (a_ned - np.array([0, 0, GRAVITY_M_S2]))
    assert vertical_accel_up(rot, f_body) == pytest.approx(0.7)


class FakeTime:
    def __init__(self, cost_s=0.0):
        self.now, self.cost_s = 100.0, cost_s
        self.sleeps = []

    def monotonic(self):
        return self.now

    def sleep(self, s):
        self.sleeps.append(s)
        self.now += s + 0.0003      # every sleep oversleeps by 0.3 ms


def test_realtime_clock_absolute_deadlines_do_not_drift():
    ft = FakeTime()
    clock = RealTimeClock(0.01, monotonic=ft.monotonic, sleep=ft.sleep)
    for _ in range(10000):
        ft.now += 0.002             # the work of one tick
        clock.wait_tick()
    # 10000 ticks of 10 ms: 100 s, plus at most one tick's oversleep, not 10000 of them.
    assert ft.now - 100.0 == pytest.approx(100.0, abs=0.001)
    assert clock.overruns == 0


def test_realtime_clock_counts_overruns_and_reanchors():
    ft = FakeTime()
    clock = RealTimeClock(0.01, monotonic=ft.monotonic, sleep=ft.sleep)
    for k in range(100):
        ft.now += 0.035 if k == 50 else 0.002   # one tick takes 35 ms
        clock.wait_tick()
    assert clock.overruns == 1
    assert not any(s <= 0 for s in ft.sleeps)  # no back-to-back catch-up


def test_lockstep_clock_never_sleeps():
    clock = LockstepClock(0.01)
    for _ in range(500):
        clock.wait_tick()
    assert clock.now_s() == pytest.approx(5.0) and clock.overruns == 0
