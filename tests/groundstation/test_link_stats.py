"""Link statistics: loss from sequence numbers (gaps, wrap, duplicates), throughput window."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.link.stats import LinkStats


def feed(stats, seqs, sysid=1, compid=1):
    for s in seqs:
        stats.on_packet(sysid, compid, s % 256)


def test_gaps_across_the_wrap_are_counted_as_lost():
    stats = LinkStats()
    sent = list(range(250, 270))                   # 250..255, 0..13
    dropped = {253, 256, 257, 266}                 # 253, 0, 1, 10
    feed(stats, [s for s in sent if s not in dropped])
    s = stats.streams[(1, 1)]
    assert (s.received, s.lost) == (len(sent) - len(dropped), len(dropped))
    assert s.loss_fraction == pytest.approx(4 / 20)


def test_duplicates_and_late_packets_never_count_negative():
    stats = LinkStats()
    feed(stats, [10, 11, 11, 12, 11, 13])          # a duplicate, then a late repeat of 11
    s = stats.streams[(1, 1)]
    assert (s.received, s.lost, s.duplicates, s.late) == (4, 0, 1, 1)


def test_streams_are_counted_per_system_and_component():
    stats = LinkStats()
    feed(stats, [0, 1, 2, 3], sysid=1, compid=1)
    feed(stats, [100, 102], sysid=1, compid=154)
    feed(stats, [7, 8], sysid=51, compid=68)       # a radio's RADIO_STATUS
    r = stats.report(0.0)
    assert r.lost == 1 and r.received == 8
    assert r.streams[(1, 154)].lost == 1 and r.streams[(1, 1)].lost == 0


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.integers(0, 255), st.lists(st.booleans(), min_size=2, max_size=1200))
def test_lost_equals_dropped_for_any_pattern_of_short_outages(start, keep):
    keep[0] = True                                 # the first packet defines the stream
    # an outage shorter than 256 - reorder_window is unambiguous modulo 256
    run = 0
    for i, k in enumerate(keep):
        run = 0 if k else run + 1
        if run >= 200:
            keep[i], run = True, 0
    last_kept = max(i for i, k in enumerate(keep) if k)
    stats = LinkStats()
    feed(stats, [start + i for i, k in enumerate(keep) if k])
    s = stats.streams[(1, 1)]
    assert s.lost == sum(1 for k in keep[:last_kept + 1] if not k)
    assert s.received == sum(keep)


def test_throughput_over_the_sliding_window_against_the_baud_budget():
    stats = LinkStats(baud=57600, window_s=5.0)
    for k in range(1000):                          # 100 B every 10 ms for 10 s: 10 kB/s
        t = 0.01 * k
        stats.on_rx_bytes(t, 100)
        if k % 2 == 0:
            stats.on_tx_bytes(t, 50)               # 50 B every 20 ms: 2.5 kB/s
    r = stats.report(9.995)
    assert r.budget_bytes_per_s == 5760.0
    assert r.rx_bytes_per_s == pytest.approx(10_000, rel=0.01)
    assert r.tx_bytes_per_s == pytest.approx(2_500, rel=0.01)
    assert r.rx_utilisation == pytest.approx(10_000 / 5760, rel=0.01)
    assert stats.rx_bytes_per_s(12.5) == pytest.approx(10_000 * (9.99 - 7.5 + 0.01) / 5, rel=0.01)
    assert stats.rx_bytes_per_s(15.0) == 0.0       # the window has emptied


def test_round_trip_summary():
    stats = LinkStats()
    assert stats.report(0.0).rtt_median_s is None
    rtts = np.random.default_rng(3).uniform(0.01, 0.05, 9)
    for r in rtts:
        stats.on_rtt(r)
    rep = stats.report(0.0)
    assert rep.rtt_min_s == rtts.min() and rep.rtt_median_s == pytest.approx(np.median(rtts))
    assert "rtt" in rep.summary()


def _stream(stats, rate_hz, t0, t1, seq0, jitter_rng=None, sysid=1, compid=1):
    """Packets at ``rate_hz`` (seeded jitter of up to a tenth of a period) from t0
    to t1; returns the next sequence number and time."""
    n = int(round((t1 - t0) * rate_hz))
    for i in range(n):
        t = t0 + i / rate_hz
        if jitter_rng is not None:
            t += jitter_rng.uniform(0.0, 0.1) / rate_hz
        stats.on_packet(sysid, compid, (seq0 + i) % 256, t)
    return seq0 + n, t0 + n / rate_hz


@pytest.mark.parametrize("unplug_s", [0.5, 2.9, 6.0, 17.3])
def test_a_long_unplug_is_counted_from_the_time_gap_across_wraps(unplug_s):
    """Issue 11 item 9: a 6 s unplug at 90 packets/s lost ~540; sequence numbers
    alone said 540 mod 256.  The oracle is the number of packets not delivered."""
    rng = np.random.default_rng(9)
    stats = LinkStats()
    seq, t = _stream(stats, 90.0, 0.0, 3.0, 17, rng)
    dropped = int(round(unplug_s * 90.0))
    seq, t = _stream(stats, 90.0, t + unplug_s, t + unplug_s + 3.0, seq + dropped, rng)
    s = stats.streams[(1, 1)]
    assert s.lost == dropped
    assert s.received == int(round(6.0 * 90.0))


def test_short_gaps_still_follow_the_sequence_numbers_exactly():
    """A gap the time cannot tell better (a few packets) is counted as mavloss does,
    even when the packets around it arrive irregularly."""
    rng = np.random.default_rng(3)
    stats = LinkStats()
    seq, t = _stream(stats, 50.0, 0.0, 2.0, 250, rng)
    stats.on_packet(1, 1, (seq + 5) % 256, t + 0.5)      # 5 lost, arriving late
    assert stats.streams[(1, 1)].lost == 5


def test_link_lost_after_silence_and_back_on_the_next_packet():
    stats = LinkStats(lost_after_s=2.0)
    assert not stats.report(0.0).link_lost                 # never up: not "lost"
    _stream(stats, 10.0, 0.0, 1.0, 0)
    assert not stats.report(1.5).link_lost
    r = stats.report(3.5)
    assert r.link_lost and r.silence_s == pytest.approx(3.5 - 0.9)
    assert "LINK LOST" in r.summary()
    stats.on_packet(1, 1, 10, 3.6)
    assert not stats.report(3.7).link_lost


def test_lost_after_must_be_positive():
    with pytest.raises(ValueError, match="lost_after_s"):
        LinkStats(lost_after_s=0.0)
