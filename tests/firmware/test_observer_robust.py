"""Robust conditioned observer (observer_robust.py) and the vqf reference, on synthetic data.

Oracle: known attitude trajectories integrated with scipy's Rotation
(synthetic_imu.py), with specific force ``R^T (a_N - g e3)`` when the body
also translates; the estimates are compared with that truth, never with
numbers the code printed.  Every RNG is seeded.
"""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from firmware_sim.firmware.observer import Observer, ObserverParams, ObserverState, RobustGains
from firmware_sim.firmware.observer_robust import AUX_MAGDIST, AUX_REST

from .synthetic_imu import G, M_I, heading_error_deg, make_record, tilt_error_deg

RESIDUAL_BIAS = (0.004, -0.005, 0.003)  # after the boot-time gyro calibration (a few mrad/s)


def make_flight_record(seconds, seed, still_s=5.0, bias=RESIDUAL_BIAS, motion=0.3, dt=0.01,
                       accel_noise=0.15, disturbance=None):
    """As synthetic_imu.make_record, but still for ``still_s`` first (the vehicle on the
    ground before take-off, as the firmware sees it), then the same smooth wobble."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds / dt))
    t = np.arange(n) * dt
    env = np.clip((t - still_s) / 2.0, 0.0, 1.0)
    env = env * env * (3.0 - 2.0 * env)
    rate = motion * env[:, None] * np.stack(
        [np.sin(0.7 * t), np.cos(0.5 * t) * 0.8, 0.5 * np.sin(0.3 * t + 1)], 1)
    rots = [Rotation.from_euler("ZYX", [30.0, 4.0, -3.0], degrees=True)]
    for k in range(n - 1):
        rots.append(rots[-1] * Rotation.from_rotvec(rate[k] * dt))
    truth = Rotation.concatenate(rots)
    gyro = rate + np.asarray(bias) + 0.005 * rng.standard_normal((n, 3))
    accel = truth.inv().apply([0.0, 0.0, -G]) + accel_noise * rng.standard_normal((n, 3))
    field = np.tile(M_I, (n, 1))
    if disturbance is not None:
        field = field + np.array([disturbance(tk) for tk in t])
    mag = truth.inv().apply(field) + 0.003 * rng.standard_normal((n, 3))
    return _Rec(t, truth, gyro, accel, mag)


class _Rec:
    def __init__(self, t, truth, gyro, accel, mag):
        self.t, self.truth, self.gyro, self.accel, self.mag = t, truth, gyro, accel, mag


def run(kind, rec, q0, dt=0.01, params=None):
    obs = Observer(params or ObserverParams(kind=kind), M_I)
    state = ObserverState(q=np.asarray(q0, float), bias_rad_s=np.zeros(3))
    qs, bs, aux = [], [], []
    for k in range(len(rec.t)):
        state = obs.step(state, rec.gyro[k], rec.accel[k], rec.mag[k], dt)
        qs.append(state.q)
        bs.append(state.bias_rad_s)
        aux.append(state.aux)
    return np.array(qs), np.array(bs), np.array(aux)


def tilts(qs, rec):
    return np.array([tilt_error_deg(qs[k], rec.truth[k]) for k in range(len(qs))])


def headings(qs, rec):
    return np.array([heading_error_deg(qs[k], rec.truth[k]) for k in range(len(qs))])


@pytest.mark.parametrize("start", ["at rest", "in motion"])
def test_robust_converges_from_90_deg_error(start):
    """Thesis property: a 90 deg initial error (roll) is removed, tilt and heading.

    At rest first (the vehicle on the ground): the rest detector learns the gyro
    bias within seconds and the tilt error goes to noise level.  In motion from
    the start, the residual bias ``b~`` is learnt only slowly (tau_bias) and,
    until then, tilts the estimate by about ``|b~| tau_acc`` (0.0071 rad/s x 3 s
    = 1.2 deg): the price of averaging the specific force over tau_acc.
    """
    if start == "at rest":
        rec = make_flight_record(seconds=40.0, seed=1)
        bound, heading_bound = 0.5, 3.0
    else:
        rec = make_record(seconds=40.0, seed=1, bias=RESIDUAL_BIAS)
        bound, heading_bound = 1.5, 4.0  # the total error includes the bias-limited tilt
    q0 = (rec.truth[0] * Rotation.from_euler("x", 90, degrees=True)).as_quat(scalar_first=True)
    assert tilt_error_deg(q0, rec.truth[0]) > 85.0
    qs, bs, _ = run("robust", rec, q0)
    tilt = tilts(qs, rec)
    print(f"robust from 90 deg, {start}: tilt max after 10 s {tilt[rec.t >= 10].max():.3f} deg, "
          f"after 30 s {tilt[rec.t >= 30].max():.3f}, heading at the end "
          f"{heading_error_deg(qs[-1], rec.truth[-1]):.3f} deg")
    assert tilt[rec.t >= 10.0].max() < bound
    assert tilt[rec.t >= 30.0].max() < 1.0
    assert headings(qs, rec)[rec.t >= 30.0].max() < heading_bound
    assert np.linalg.norm(bs, axis=1).max() <= RobustGains().bias_clip + 1e-12


def test_magnetic_disturbance_leaves_robust_roll_pitch_alone():
    """Thesis property 4 for the robust variant: 0.3 G for 5 s moves roll/pitch < 0.5 deg.

    As the conditioned observer's test: the same data without the disturbance
    separates the disturbance's own effect (which, by construction, can only
    come in through the bias) from the noise.  The detector must also have
    seen the disturbance (|m| is 1.5x the reference's).
    """
    on = (60.0, 65.0)
    disturb = lambda t: np.array([0.3, 0.0, 0.0]) if on[0] <= t < on[1] else np.zeros(3)  # noqa: E731
    kw = dict(seconds=70.0, seed=2)
    rec, clean = make_flight_record(disturbance=disturb, **kw), make_flight_record(**kw)
    window = (rec.t >= on[0]) & (rec.t < on[1] + 1.0)
    q0 = rec.truth[0].as_quat(scalar_first=True)
    qr, _, aux = run("robust", rec, q0)
    qr_clean, _, _ = run("robust", clean, q0)
    worst = tilts(qr, rec)[window].max()
    caused = max(tilt_error_deg(qr[k], Rotation.from_quat(qr_clean[k], scalar_first=True))
                 for k in np.flatnonzero(window))
    print(f"robust: max tilt error during 0.3 G {worst:.3f} deg, of which the disturbance {caused:.4f}")
    assert worst < 0.5
    assert caused < 0.05
    inside = (rec.t >= on[0] + 0.1) & (rec.t < on[1])
    assert aux[inside, AUX_MAGDIST].mean() > 0.95
    # and the heading, held on the gyro, did not follow the disturbed field
    assert headings(qr, rec)[window].max() < 1.5


def test_disturbance_detection_keeps_heading_where_conditioned_follows_the_field():
    """A 0.3 G disturbance held 20 s: the conditioned observer's heading follows the
    wrong field (by design it trusts it), the robust one's stays on the gyro."""
    on = (40.0, 60.0)
    disturb = lambda t: np.array([0.0, 0.3, 0.0]) if on[0] <= t < on[1] else np.zeros(3)  # noqa: E731
    rec = make_flight_record(seconds=60.0, seed=9, disturbance=disturb)
    q0 = rec.truth[0].as_quat(scalar_first=True)
    qr, _, _ = run("robust", rec, q0)
    qc, _, _ = run("conditioned", rec, q0)
    late = (rec.t >= on[0] + 10.0) & (rec.t < on[1])
    hr, hc = headings(qr, rec)[late].max(), headings(qc, rec)[late].max()
    print(f"heading error late in a 20 s disturbance: robust {hr:.2f} deg, conditioned {hc:.2f} deg")
    assert hr < 3.0
    assert hc > 10.0


def _translating_record(seconds=60.0, dt=0.01, seed=11):
    """Level-ish body swinging through a horizontal figure: a_N = d2p/dt2, |a| up to 4.6 m/s^2.

    Position p(t) = env(t) (A sin w1 t, A sin w2 t, 0), env a smoothstep from 5 s to
    7 s (still before: the vehicle on the ground); the attitude wobbles slowly.
    Specific force f_B = R^T (a_N - g e3) (level and still: (0, 0, -g)).
    """
    rng = np.random.default_rng(seed)
    n = int(round(seconds / dt))
    t = np.arange(n) * dt
    amp, w1, w2 = 0.25, 4.0, 3.0
    env = np.clip((t - 5.0) / 2.0, 0.0, 1.0)  # still 5 s (on the ground), then moving
    env = (env * env * (3.0 - 2.0 * env))[:, None]
    # p = env * (A sin w1 t, A sin w2 t, 0): differentiated exactly below would need env';
    # env only ramps once, so its terms are kept (a_N is p'' in full).
    s1, s2, c1, c2 = np.sin(w1 * t), np.sin(w2 * t), np.cos(w1 * t), np.cos(w2 * t)
    e = env[:, 0]
    u = np.clip((t - 5.0) / 2.0, 0.0, 1.0)
    ramp = (u > 0) & (u < 1)
    de = np.where(ramp, 3.0 * (2 * u - 2 * u * u) / 2.0, 0.0)   # d env / dt
    dde = np.where(ramp, 3.0 * (2 - 4 * u) / 4.0, 0.0)          # d2 env / dt2
    ax = amp * (dde * s1 + 2 * de * w1 * c1 - e * w1**2 * s1)
    ay = amp * (dde * s2 + 2 * de * w2 * c2 - e * w2**2 * s2)
    a_n = np.stack([ax, ay, np.zeros(n)], 1)
    rate = 0.2 * env * np.stack([np.sin(0.3 * t), np.cos(0.25 * t), 0.5 * np.sin(0.2 * t)], 1)
    rots = [Rotation.identity()]
    for k in range(n - 1):
        rots.append(rots[-1] * Rotation.from_rotvec(rate[k] * dt))
    truth = Rotation.concatenate(rots)
    gyro = rate + np.asarray(RESIDUAL_BIAS) + 0.003 * rng.standard_normal((n, 3))
    accel = truth.inv().apply(a_n - np.array([0.0, 0.0, G])) + 0.1 * rng.standard_normal((n, 3))
    mag = truth.inv().apply(M_I) + 0.003 * rng.standard_normal((n, 3))
    return _Rec(t, truth, gyro, accel, mag)


def test_linear_acceleration_averages_out_in_the_inertial_frame():
    """Horizontal acceleration of up to 4.6 m/s^2 at 0.5-0.6 Hz: the conditioned
    observer reads it as tilt (atan(a/g) up to 25 deg, through its k1 = 1 rad/s
    loop); low-passed in the quasi-inertial frame (Butterworth, f_c = 0.075 Hz,
    about (f_c/f)^2 = 1/60 at 0.6 Hz) it averages out: velocity is bounded."""
    rec = _translating_record()
    q0 = rec.truth[0].as_quat(scalar_first=True)
    qr, _, _ = run("robust", rec, q0)
    qc, _, _ = run("conditioned", rec, q0)
    late = rec.t >= 10.0
    tr, tc = tilts(qr, rec)[late], tilts(qc, rec)[late]
    print(f"tilt RMS under linear acceleration: robust {np.sqrt(np.mean(tr**2)):.3f} deg "
          f"(max {tr.max():.3f}), conditioned {np.sqrt(np.mean(tc**2)):.3f} deg (max {tc.max():.3f})")
    assert tr.max() < 1.0
    assert np.sqrt(np.mean(tr**2)) < 0.5
    assert np.sqrt(np.mean(tc**2)) > 5.0 * np.sqrt(np.mean(tr**2))


def test_rest_detection_learns_the_gyro_bias_in_seconds():
    """Still for 10 s with a 0.015 rad/s bias: at rest the bias estimate follows the
    low-passed gyro (tau ~1 s) instead of the thesis's k1/k3 = 32 s."""
    bias = np.array([0.012, -0.008, 0.005])
    rec = make_record(seconds=10.0, seed=12, bias=bias, motion=0.0, accel_noise=0.05)
    q0 = rec.truth[0].as_quat(scalar_first=True)
    _, br, aux = run("robust", rec, q0)
    _, bc, _ = run("conditioned", rec, q0)
    assert aux[rec.t >= 2.0, AUX_REST].min() == 1.0
    print(f"bias error after 6 s still: robust {np.linalg.norm(br[600] - bias):.5f}, "
          f"conditioned {np.linalg.norm(bc[600] - bias):.5f} rad/s")
    np.testing.assert_allclose(br[rec.t >= 6.0], np.broadcast_to(bias, br[rec.t >= 6.0].shape), atol=1e-3)
    assert np.linalg.norm(bc[600] - bias) > 3e-3  # the thesis loop is still learning


def test_motion_is_not_rest():
    rec = make_record(seconds=10.0, seed=13, motion=0.3)
    _, _, aux = run("robust", rec, rec.truth[0].as_quat(scalar_first=True))
    assert aux[:, AUX_REST].max() == 0.0


def test_external_reset_restarts_from_the_given_attitude():
    """A state whose q is not the last returned one (a reset) restarts the filter from it:
    the start-up phase takes this sample's specific force as the vertical and the first
    field reading's heading at full gain (1/n, n = 1), so a 20 deg roll and 40 deg yaw
    error handed in are gone after one step."""
    rec = make_record(seconds=5.0, seed=14, bias=(0.0, 0.0, 0.0), accel_noise=0.02, mag_noise=0.0005)
    obs = Observer(ObserverParams(kind="robust"), M_I)
    state = ObserverState(q=rec.truth[0].as_quat(scalar_first=True))
    for k in range(300):
        state = obs.step(state, rec.gyro[k], rec.accel[k], rec.mag[k], 0.01)
    wrong = (rec.truth[300] * Rotation.from_euler("zx", [40, 20], degrees=True)).as_quat(scalar_first=True)
    assert heading_error_deg(wrong, rec.truth[300]) > 40.0
    k = 301
    fresh = obs.step(ObserverState(q=wrong, bias_rad_s=state.bias_rad_s, aux=state.aux),
                     rec.gyro[k], rec.accel[k], rec.mag[k], 0.01)
    assert heading_error_deg(fresh.q, rec.truth[k]) < 2.0  # total angle: from > 40 deg
    assert tilt_error_deg(fresh.q, rec.truth[k]) < 0.5


@pytest.mark.parametrize("seed", [1, 5])
def test_vqf_kind_tracks_the_truth(seed):
    """The reference estimator through the firmware's interface (frame conversion ENU -> NED
    and the declination): after it settles its attitude matches the truth."""
    rec = make_record(seconds=30.0, seed=seed, bias=RESIDUAL_BIAS)
    qs, bs, _ = run("vqf", rec, [1.0, 0, 0, 0])
    late = rec.t >= 20.0
    assert tilts(qs, rec)[late].max() < 1.0
    assert headings(qs, rec)[late].max() < 3.0
