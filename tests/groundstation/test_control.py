"""Flow laws (4.29)-(4.30), thrust vector -> setpoint (4.31) and flow odometry (5.1)."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from flightmath import quaternion as Q
from groundstation.control import odometry
from groundstation.control.flow_control import FlowControlState, FlowGains, hover, landing
from groundstation.control.thrust_vector import attitude_from_thrust_vector

G, M = 9.81, 1.23
TILT = math.radians(20)
comp = st.floats(-4.0, 4.0)


@settings(max_examples=300, deadline=None)
@given(comp, comp, st.floats(5.0, 25.0), st.floats(-math.pi, math.pi))
def test_setpoint_reproduces_the_thrust_vector_where_no_clamp_acts(ux, uy, uz, yaw):
    u = np.array([ux, uy, uz])
    sp = attitude_from_thrust_vector(u, yaw, TILT, 0.5, 40.0)
    if sp.tilt_clamped or sp.thrust_clamped:
        return
    np.testing.assert_allclose(sp.thrust_n * Q.rotate(sp.q, np.array([0, 0, 1.0])), u, atol=1e-9)
    # Heading held: the Z-Y-X yaw of the setpoint is the requested yaw.
    err = Q.to_euler(sp.q)[2] - yaw
    assert abs(math.atan2(math.sin(err), math.cos(err))) < 1e-9


def test_tilt_clamp_keeps_the_vertical_part():
    u = np.array([10.0, 0.0, 12.0])
    sp = attitude_from_thrust_vector(u, 0.0, TILT, 0.5, 40.0)
    b3 = Q.rotate(sp.q, np.array([0, 0, 1.0]))
    assert sp.tilt_clamped
    assert math.degrees(math.acos(b3[2])) == pytest.approx(20.0)
    assert sp.thrust_n * b3[2] == pytest.approx(12.0)
    up = attitude_from_thrust_vector([0.0, 0.0, -3.0], 0.0, TILT, 0.5, 40.0)
    assert up.tilt_clamped and Q.rotate(up.q, np.array([0, 0, 1.0]))[2] == pytest.approx(1.0)
    big = attitude_from_thrust_vector([0.0, 0.0, 80.0], 0.0, TILT, 0.5, 36.7)
    assert big.thrust_clamped and big.thrust_n == 36.7
    with pytest.raises(ValueError, match="not finite"):
        attitude_from_thrust_vector([math.nan, 0, 10], 0.0, TILT, 0.5, 40.0)


def _point_mass(law, x0, t_end, h_of_platform=lambda t: 0.0, v_platform=lambda t: 0.0,
                disturbance=np.zeros(3), dt=0.04):
    """m v' = m g e3 - u + f_d with u from the law at 25 Hz on ideal flow."""
    x = np.array(x0, dtype=float)     # position NED (z: -height above floor), velocity
    state = FlowControlState(np.zeros(3))
    log = []
    t = 0.0
    while t < t_end - 1e-9:
        d = -x[2] - h_of_platform(t)   # height above the platform
        w = (x[3:] - np.array([0, 0, -v_platform(t)])) / d
        u, state = law(state, w, dt)
        sol = solve_ivp(lambda _t, y: np.concatenate([y[3:], G * np.array([0, 0, 1.0])
                                                      - u / M + disturbance / M]),
                        (t, t + dt), x, rtol=1e-9, atol=1e-12)
        x = sol.y[:, -1]
        t += dt
        log.append((t, d, w, x.copy()))
    return log


def test_hover_law_stops_drift_and_cancels_a_constant_push():
    gains = FlowGains()
    law = lambda s, w, dt: hover(s, w, dt, M, gains)  # noqa: E731
    push = np.array([0.4, -0.3, 0.5])   # N: wind and a mass error
    log = _point_mass(law, [0, 0, -1.5, 0.3, -0.2, 0.1], 20.0, disturbance=push)
    t, d, w, x = log[-1]
    assert np.linalg.norm(x[3:]) < 1e-3           # integral action: no steady drift
    assert np.linalg.norm(w) < 1e-3


@pytest.mark.parametrize("dt", [0.002, 0.04])
def test_landing_law_gives_exponential_height(dt):
    """(4.30): after the transient, h(t) ~ h(t1) exp(-w* (t - t1)).

    Not exact: holding h = h0 exp(-lambda t) needs the deceleration
    lambda^2 h = k (lambda - w*), so lambda = w* + w*^2 h / k to first order
    (1% at h = 0.5 m): checked below against that closed form.
    """
    tol = 0.02
    gains = FlowGains(landing_k_1_s=15.0, landing_w_star_1_s=0.3)
    law = lambda s, w, dt: landing(s, w, dt, M, gains)  # noqa: E731
    log = _point_mass(law, [0, 0, -2.0, 0, 0, 0], 8.0, dt=dt)
    t = np.array([r[0] for r in log])
    h = np.array([r[1] for r in log])
    late = t > 2.0
    rate = -np.polyfit(t[late], np.log(h[late]), 1)[0]
    assert rate == pytest.approx(0.3, rel=tol)
    assert np.all(np.diff(h[t > 0.5]) < 0)       # monotonic descent
    wz = np.array([r[2][2] for r in log])
    np.testing.assert_allclose((wz - 0.3)[late], 0.3 ** 2 * h[late] / 15.0, rtol=0.25, atol=2e-4)


def test_landing_on_heaving_platform_tracks_relative_divergence():
    gains = FlowGains(landing_k_1_s=15.0, landing_w_star_1_s=0.3)
    law = lambda s, w, dt: landing(s, w, dt, M, gains)  # noqa: E731
    deck = lambda t: 0.1 * math.sin(0.6 * math.pi * t)            # noqa: E731
    deck_v = lambda t: 0.1 * 0.6 * math.pi * math.cos(0.6 * math.pi * t)  # noqa: E731
    log = _point_mass(law, [0, 0, -2.0, 0, 0, 0], 8.0, deck, deck_v)
    wz = np.array([r[2][2] for r in log if r[0] > 2.0])
    assert np.abs(wz - 0.3).max() < 0.05            # the relative divergence is held


def test_integral_is_bounded_for_anti_windup():
    gains = FlowGains()
    s = FlowControlState(np.zeros(3))
    for _ in range(1000):
        u, s = hover(s, [1.0, -1.0, 1.0], 0.04, M, gains)
    np.testing.assert_allclose(np.abs(np.array(gains.ki_n) * s.integral), gains.integral_limit_n)
    frozen = FlowControlState(np.zeros(3))
    _, frozen = hover(frozen, [1.0, 1.0, 1.0], 0.04, M, gains, saturated=(True, False, True))
    np.testing.assert_allclose(frozen.integral, [0.0, 0.04, 0.0])


def test_odometry_recovers_height_ratio_and_relative_position():
    """A known trajectory: h = 2 exp(-0.2 t), x = 0.5 t, over a static floor."""
    t = np.linspace(0, 5, 126)        # 25 Hz
    h = 2.0 * np.exp(-0.2 * t)
    hdot = -0.2 * h
    vx, vy = 0.5, -0.1
    w = np.column_stack([vx / h, vy / h, -hdot / h])
    odo = odometry.start(t[0], w[0])
    for tk, wk in zip(t[1:], w[1:]):
        odo = odometry.update(odo, tk, wk)
    assert odo.h_ratio == pytest.approx(h[-1] / h[0], rel=1e-9)
    np.testing.assert_allclose(odo.position_over_h0, [vx * 5 / 2.0, vy * 5 / 2.0], rtol=2e-4)


def test_scheduled_landing_gain_keeps_the_descent_pole_fixed():
    """Linearised (4.30): v' = -k (v/h - w*), pole -k/h.  With k = min(k0, p h)
    the pole is -p below h = k0/p, so it no longer runs away near the deck."""
    from groundstation.control.flow_control import scheduled_landing_gain
    gains = FlowGains(landing_k_1_s=32.0, landing_pole_1_s=2.5)
    for h in (0.2, 0.5, 1.0, 5.0):
        k = scheduled_landing_gain(gains, h)
        assert k / h == pytest.approx(2.5)
    assert scheduled_landing_gain(gains, 20.0) == 32.0
    assert scheduled_landing_gain(gains, math.nan) == 32.0
    assert scheduled_landing_gain(FlowGains(landing_pole_1_s=0.0), 0.3) == FlowGains().landing_k_1_s
