"""Attitude telemetry interpolation against scipy's Slerp, sign flips, time mapping."""
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from flightmath.mavlink_codec import make_codec, mavlink
from groundstation.link.telemetry import AttitudeBuffer
from groundstation.link.timesync import TimeSync


def to_scipy(q):            # (w, x, y, z) -> scipy's scalar-last
    q = np.asarray(q)
    return Rotation.from_quat(np.concatenate([q[..., 1:], q[..., :1]], axis=-1))


def from_scipy(r):
    x = r.as_quat()
    return np.concatenate([x[..., 3:], x[..., :3]], axis=-1)


def angle_between(q_ours, r_ref):
    return (to_scipy(q_ours) * r_ref.inv()).magnitude()


def trajectory(rng, n=200, rate_hz=50.0):
    """Irregular sample times and a tumbling attitude (up to ~3 rad/s, large angles)."""
    t = 40.0 + np.cumsum(rng.uniform(0.6, 1.4, n) / rate_hz)
    rv = np.stack([1.2 * np.sin(1.3 * t), 0.9 * np.cos(0.7 * t), 2.5 * np.sin(0.4 * t)], axis=1)
    rots = Rotation.from_rotvec(rv)
    omega = rng.normal(0.0, 1.0, (n, 3))
    return t, rots, omega


def filled(t, rots, omega, sign=None, **kw):
    buf = AttitudeBuffer(**kw)
    q = from_scipy(rots)
    for k in range(len(t)):
        s = 1.0 if sign is None else sign[k]
        assert buf.add(t[k], s * q[k], omega[k])
    return buf


def test_slerp_matches_scipy_and_rates_are_linear():
    rng = np.random.default_rng(10)
    t, rots, omega = trajectory(rng)
    buf = filled(t, rots, omega)
    ref = Slerp(t, rots)
    for tq in rng.uniform(t[0], t[-1], 500):
        q, w = buf.at_vehicle_time(tq)
        assert angle_between(q, ref([tq]))[0] < 1e-9
        k = np.searchsorted(t, tq, side="right")
        w_ref = [np.interp(tq, t[k - 1:k + 1], omega[k - 1:k + 1, i]) for i in range(3)]
        np.testing.assert_allclose(w, w_ref, atol=1e-12)


def test_sign_flipped_samples_interpolate_along_the_short_path():
    rng = np.random.default_rng(11)
    t, rots, omega = trajectory(rng, n=60)
    flips = np.where(np.arange(60) % 2 == 0, 1.0, -1.0)     # q, -q, q, -q ...
    buf = filled(t, rots, omega, sign=flips)
    ref = Slerp(t, rots)
    mids = 0.5 * (t[:-1] + t[1:])
    worst = max(angle_between(buf.at_vehicle_time(tm)[0], ref([tm]))[0] for tm in mids)
    assert worst < 1e-9
    # the long way round would be off by nearly a full turn between neighbours
    naive = from_scipy(rots) * flips[:, None]
    lerp = 0.5 * (naive[:-1] + naive[1:])
    assert np.any(np.linalg.norm(lerp, axis=1) < 0.5)


def test_outside_the_span_and_across_holes():
    rng = np.random.default_rng(12)
    t, rots, omega = trajectory(rng, n=20)
    buf = filled(t, rots, omega, hold_s=0.025, max_gap_s=0.25)
    assert buf.at_vehicle_time(t[0] - 1e-6) is None
    dt = 0.02                                             # within hold_s: constant-rate step
    q, w = buf.at_vehicle_time(t[-1] + dt)
    expect = rots[-1] * Rotation.from_rotvec(omega[-1] * dt)
    assert angle_between(q, expect) < 1e-12 and np.array_equal(w, omega[-1])
    assert buf.at_vehicle_time(t[-1] + 0.03) is None
    buf.add(t[-1] + 0.5, from_scipy(rots[-1]), omega[-1])  # half a second of lost samples
    assert buf.at_vehicle_time(t[-1] + 0.25) is None


def test_ring_buffer_is_bounded_and_correct_across_the_wrap():
    rng = np.random.default_rng(13)
    t, rots, omega = trajectory(rng, n=700)
    buf = filled(t, rots, omega, capacity=256)
    assert len(buf) == 256
    assert buf.span_vehicle_s == (t[-256], t[-1])
    assert buf.at_vehicle_time(t[-257]) is None
    ref = Slerp(t, rots)
    for tq in rng.uniform(t[-256], t[-1], 200):
        assert angle_between(buf.at_vehicle_time(tq)[0], ref([tq]))[0] < 1e-9


def test_out_of_order_samples_are_dropped_and_a_reboot_clears():
    buf = AttitudeBuffer(reboot_s=1.0)
    q = np.array([1.0, 0, 0, 0])
    assert buf.add(10.0, q, np.zeros(3)) and buf.add(10.02, q, np.zeros(3))
    assert not buf.add(10.01, q, np.zeros(3)) and buf.dropped == 1
    assert buf.add(0.5, q, np.zeros(3)) and buf.reboots == 1 and len(buf) == 1
    assert not buf.add(0.6, [0, 0, 0, 0], np.zeros(3))         # not a rotation


def test_host_time_maps_through_timesync_and_increments_match_scipy():
    rng = np.random.default_rng(14)
    offset = 123.456                                   # vehicle boot time - host time
    ts = TimeSync()
    for k in range(20):                                # a symmetric 8 ms link
        t_host = 1000.0 + 0.5 * k
        ts1 = ts.make_request(t_host)
        ts.on_reply(int(round((t_host + 0.004 + offset) * 1e9)), ts1, t_host + 0.008)
    t, rots, omega = trajectory(rng)
    buf = AttitudeBuffer(ts)
    codec, rx = make_codec(1, 1), make_codec(255, 190)
    q = from_scipy(rots)
    t_ms = np.round(t * 1000.0)                        # ATTITUDE_QUATERNION is in whole ms
    for k in range(len(t)):
        packet = mavlink.MAVLink_attitude_quaternion_message(
            int(t_ms[k]), *q[k], *omega[k]).pack(codec)
        (msg,) = rx.parse_buffer(bytes(packet))
        buf.add_message(msg)
    ref = Slerp(t_ms / 1000.0, rots)
    t0_host = t_ms[10] / 1000.0 - offset + 0.0042
    t1_host = t0_host + 0.04                           # one 25 Hz frame later
    q0, _ = buf.attitude_at(t0_host)
    assert angle_between(q0, ref([t0_host + offset]))[0] < 1e-6      # float32 on the wire
    dq = buf.attitude_increment(t0_host, t1_host)
    ref_dq = ref([t0_host + offset])[0].inv() * ref([t1_host + offset])[0]
    assert angle_between(dq, ref_dq) < 1e-6
    assert buf.attitude_at(t_ms[0] / 1000.0 - offset - 0.1) is None
    assert AttitudeBuffer(TimeSync()).attitude_at(0.0) is None       # not synced yet


def test_rate_increment_integrates_the_rates_not_the_attitudes():
    """The reported attitudes carry an observer correction the rates do not: the
    increment must follow the rates.  Oracle: scipy's Rotation of a known
    piecewise-linear rate profile."""
    from scipy.spatial.transform import Rotation
    from groundstation.link.telemetry import AttitudeBuffer
    buf = AttitudeBuffer(None, capacity=64)
    t = np.arange(0.0, 0.5, 0.02)
    omega = np.column_stack([np.sin(3 * t), 0.5 * np.cos(2 * t), 0.2 + 0 * t])
    for k, tk in enumerate(t):
        # Attitudes deliberately wrong (a fixed tilt): only the rates may matter.
        buf.add(tk, (0.9, 0.1, 0.3, 0.3), omega[k])
    dq = buf.rate_increment(0.05, 0.33)
    # Oracle: fine Euler-free integration of the same piecewise-linear rate with scipy.
    ts = np.linspace(0.05, 0.33, 20001)
    w_fine = np.column_stack([np.interp(ts, t, omega[:, i]) for i in range(3)])
    r = Rotation.identity()
    for a, b, wa, wb in zip(ts[:-1], ts[1:], w_fine[:-1], w_fine[1:]):
        r = r * Rotation.from_rotvec(0.5 * (wa + wb) * (b - a))
    got = Rotation.from_quat(dq, scalar_first=True)
    # One midpoint exponential per 20 ms piece: coning error ~1e-5 rad (0.01 px).
    assert (r.inv() * got).magnitude() < 5e-5
    assert buf.rate_increment(0.33, 0.05) is None and buf.rate_increment(-1.0, 0.1) is None
