"""TIMESYNC clock mapping against a synthetic vehicle clock with random one-way delays."""
import numpy as np
import pytest

from groundstation.link.timesync import NotSyncedError, TimeSync

OFFSET_S = 123.456


def exchange(ts, rng, t_host, *, offset=OFFSET_S, drift=0.0, spike_p=0.2, max_spike_s=0.4):
    """One request/answer; the vehicle reads its clock when the request arrives."""
    up = 0.005 + rng.exponential(0.005)            # 28-byte frame at 57600 + queueing
    down = 0.005 + rng.exponential(0.005)
    if rng.random() < spike_p:                     # stuck behind a burst of telemetry
        up += rng.uniform(0.05, max_spike_s)
    ts1 = ts.make_request(t_host)
    t_arrive = t_host + up
    tc1 = int(round((t_arrive * (1.0 + drift) + offset) * 1e9))
    t_back = t_arrive + down
    return ts.on_reply(tc1, ts1, t_back), (tc1 * 1e-9 - (t_host + t_back) / 2)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_recovers_the_offset_within_1_ms_despite_queueing_spikes(seed):
    rng = np.random.default_rng(seed)
    ts = TimeSync()
    naive = []
    for k in range(120):                           # one minute at 2 Hz
        _, sample = exchange(ts, rng, 5000.0 + 0.5 * k)
        naive.append(sample)
    t = 5000.0 + 60.0
    assert abs(ts.host_to_vehicle_s(t) - (t + OFFSET_S)) < 1e-3
    assert abs(ts.vehicle_to_host_s(t + OFFSET_S) - t) < 1e-3
    # the oracle for why the selection matters: averaging every sample is biased by the spikes
    assert abs(np.mean(naive) - OFFSET_S) > 5e-3


def test_rejects_round_trips_above_the_limit_and_foreign_replies():
    rng = np.random.default_rng(4)
    ts = TimeSync(max_rtt_s=1.0)
    for k in range(20):
        exchange(ts, rng, 10.0 + 0.5 * k, spike_p=0.0)
    before = ts.offset_at(20.0)
    ts1 = ts.make_request(30.0)                    # answered 1.5 s later, lopsided
    assert ts.on_reply(int((30.0 + 1.4 + OFFSET_S) * 1e9), ts1, 31.5) is None
    assert ts.on_reply(int((31.0 + OFFSET_S) * 1e9), 999_999, 31.01) is None   # not ours
    assert ts.offset_at(20.0) == before
    assert ts.rejected == 2


def test_follows_a_vehicle_crystal_50_ppm_fast():
    rng = np.random.default_rng(5)
    ts = TimeSync()
    for k in range(240):                           # two minutes
        exchange(ts, rng, 100.0 + 0.5 * k, drift=50e-6)
    t = 100.0 + 120.0
    assert ts.drift == pytest.approx(50e-6, abs=25e-6)
    assert abs(ts.host_to_vehicle_s(t) - (t * (1 + 50e-6) + OFFSET_S)) < 1e-3


def test_round_trip_and_inverse_mapping():
    ts = TimeSync()
    with pytest.raises(NotSyncedError):
        ts.host_to_vehicle_s(0.0)
    rng = np.random.default_rng(6)
    for k in range(40):
        rtt, _ = exchange(ts, rng, 1.0 + 0.5 * k, drift=30e-6, spike_p=0.0)
        assert rtt == pytest.approx(ts.rtt_s) and rtt > 0.01
    for t in (0.0, 7.3, 100.0):
        assert ts.vehicle_to_host_s(ts.host_to_vehicle_s(t)) == pytest.approx(t, abs=1e-9)


def test_a_vehicle_reboot_restarts_the_estimate():
    rng = np.random.default_rng(7)
    ts = TimeSync(reset_after=3)
    for k in range(20):
        exchange(ts, rng, 1000.0 + 0.5 * k, spike_p=0.0)
    # the vehicle rebooted: its boot clock is now ~0 at host time 1010
    for k in range(2):
        assert exchange(ts, rng, 1010.0 + 0.5 * k, offset=-1010.0, spike_p=0.0)[0] is None
    assert abs(ts.offset_at(1011.0) - OFFSET_S) < 1e-3     # two outliers change nothing
    exchange(ts, rng, 1011.0, offset=-1010.0, spike_p=0.0)
    assert ts.resets == 1 and abs(ts.offset_at(1011.0) + 1010.0) < 0.01
