"""Link statistics: packet loss, throughput against the baud budget, round trip.

Pure: every method takes the time as an argument; the client passes its clock.
Not thread-safe by itself (the client holds a lock around it).

Loss.  Each MAVLink sender stamps its packets with a sequence number that
counts 0..255 per (system id, component id) and wraps.  For a packet arriving
with ``seq`` after ``last``, ``d = (seq - last) mod 256``:

* ``d == 1``: the next one, nothing lost;
* ``d == 0``: a duplicate, counted as such and not as a loss;
* ``256 - reorder_window <= d <= 255``: a packet from just before ``last``,
  i.e. late or duplicated; counted as ``late`` and it does not move ``last``
  (a serial radio does not reorder, so this is rare);
* otherwise ``d - 1`` packets were lost.

A gap longer than ``256 - reorder_window`` packets is indistinguishable from
a short one modulo 256 by the sequence numbers alone, so the arrival time is
used too (when the caller gives it): each stream keeps its recent packet rate
``r`` (packets over the span of its last ``RATE_PACKETS`` arrivals), and after
a silence of ``dt`` about ``n = r dt`` packets were due.  When ``n`` reaches
``WRAP_AMBIGUOUS`` (a count the sequence number cannot be trusted to tell
from ``n - 256``), the gap is taken as the ``d - 1 + 256 k`` lost packets
with ``k >= 0`` closest to ``n``.  For short gaps ``received`` and ``lost``
are the numbers mavlink's ``mavloss`` would give.

Link lost.  No packet at all for ``lost_after_s`` (default 2 s: two missed
heartbeats): :attr:`LinkReport.link_lost` is set, and whatever the last
packets said (mode, armed) is stale.

Throughput.  Bytes each way in the last ``window_s`` seconds divided by
``window_s`` (so it reads low during the first window), against the serial
budget ``baud / 10`` bytes per second (8N1 framing: 10 bits a byte).
"""
from __future__ import annotations

import collections
import dataclasses
import statistics


RATE_PACKETS = 64        # arrivals a stream's rate is estimated over
WRAP_AMBIGUOUS = 128     # packets due in a silence beyond which sequence numbers alone may lie


@dataclasses.dataclass
class StreamLoss:
    last_seq: int
    received: int = 1
    lost: int = 0
    duplicates: int = 0
    late: int = 0
    lost_in_silences: int = 0      # of ``lost``: estimated from the time gap (wraps)
    arrivals: collections.deque = dataclasses.field(
        default_factory=lambda: collections.deque(maxlen=RATE_PACKETS), repr=False, compare=False)

    def rate_hz(self) -> float | None:
        """Packets per second over the recent arrivals, or None (too few)."""
        a = self.arrivals
        if len(a) < 8 or a[-1] <= a[0]:
            return None
        return (len(a) - 1) / (a[-1] - a[0])

    @property
    def loss_fraction(self) -> float:
        total = self.received + self.lost
        return self.lost / total if total else 0.0


@dataclasses.dataclass(frozen=True)
class LinkReport:
    received: int
    lost: int
    duplicates: int
    late: int
    loss_fraction: float
    rx_bytes_per_s: float
    tx_bytes_per_s: float
    budget_bytes_per_s: float
    rx_utilisation: float
    tx_utilisation: float
    rtt_last_s: float | None
    rtt_min_s: float | None
    rtt_median_s: float | None
    bad_data: int
    streams: dict
    silence_s: float | None = None     # since the last packet; None: none yet
    link_lost: bool = False

    def summary(self) -> str:
        rtt = "-" if self.rtt_median_s is None else f"{self.rtt_median_s * 1e3:.1f} ms"
        lost = f"LINK LOST ({self.silence_s:.1f} s silent), " if self.link_lost else ""
        return (f"{lost}loss {100 * self.loss_fraction:.1f}% ({self.lost}/{self.received + self.lost}), "
                f"rx {self.rx_bytes_per_s:.0f} B/s ({100 * self.rx_utilisation:.0f}%), "
                f"tx {self.tx_bytes_per_s:.0f} B/s ({100 * self.tx_utilisation:.0f}%) "
                f"of {self.budget_bytes_per_s:.0f} B/s, rtt {rtt}, bad {self.bad_data}")


class _Window:
    """Sum of byte counts in a sliding time window."""

    def __init__(self, window_s: float):
        self.window_s = window_s
        self._events = collections.deque()
        self._sum = 0
        self.total = 0

    def add(self, t_s: float, n: int) -> None:
        self._events.append((t_s, n))
        self._sum += n
        self.total += n
        self._expire(t_s)

    def rate(self, t_s: float) -> float:
        self._expire(t_s)
        return self._sum / self.window_s

    def _expire(self, t_s: float) -> None:
        cutoff = t_s - self.window_s
        while self._events and self._events[0][0] <= cutoff:
            self._sum -= self._events.popleft()[1]


class LinkStats:
    def __init__(self, baud: int = 57600, *, window_s: float = 5.0, reorder_window: int = 16,
                 rtt_samples: int = 32, lost_after_s: float = 2.0):
        if not 0 <= reorder_window < 128:
            raise ValueError(f"reorder_window must be in 0..127, got {reorder_window}")
        if not lost_after_s > 0:
            raise ValueError(f"lost_after_s must be > 0, got {lost_after_s}")
        self.lost_after_s = lost_after_s
        self.last_packet_s: float | None = None
        self.baud = baud
        self.reorder_window = reorder_window
        self.streams: dict[tuple[int, int], StreamLoss] = {}
        self._rx, self._tx = _Window(window_s), _Window(window_s)
        self._rtts = collections.deque(maxlen=rtt_samples)
        self.bad_data = 0

    @property
    def budget_bytes_per_s(self) -> float:
        return self.baud / 10.0

    def on_packet(self, sysid: int, compid: int, seq: int, t_s: float | None = None) -> None:
        """A good packet; ``t_s`` (its arrival on the caller's clock) lets a long
        silence be counted right across sequence wraps."""
        key = (sysid, compid)
        if t_s is not None:
            self.last_packet_s = t_s if self.last_packet_s is None else max(self.last_packet_s, t_s)
        s = self.streams.get(key)
        if s is None:
            s = self.streams[key] = StreamLoss(last_seq=seq)
            if t_s is not None:
                s.arrivals.append(t_s)
            return
        d = (seq - s.last_seq) % 256
        due = self._due_in_silence(s, t_s)
        if due is not None and due >= WRAP_AMBIGUOUS:
            # d - 1 + 256 k lost for some k >= 0: the k the elapsed time says.
            k = max(0, round((due - d) / 256))
            lost = d - 1 + 256 * k if d else 256 * max(k, 1) - 1
            s.lost += lost
            s.lost_in_silences += lost
            s.received += 1
            s.last_seq = seq
        elif d == 0:
            s.duplicates += 1
        elif d >= 256 - self.reorder_window:
            s.late += 1
        else:
            s.lost += d - 1
            s.received += 1
            s.last_seq = seq
        if t_s is not None:
            s.arrivals.append(t_s)

    @staticmethod
    def _due_in_silence(s: StreamLoss, t_s: float | None) -> float | None:
        """Packets the stream's rate says were due since its last arrival, or None."""
        rate = s.rate_hz()
        if t_s is None or rate is None:
            return None
        return rate * (t_s - s.arrivals[-1])

    def silence_s(self, t_s: float) -> float | None:
        return None if self.last_packet_s is None else t_s - self.last_packet_s

    def link_lost(self, t_s: float) -> bool:
        """No packet for ``lost_after_s``: what the vehicle said last is stale.
        (Before any packet the link is not "lost": it was never up.)"""
        silence = self.silence_s(t_s)
        return silence is not None and silence > self.lost_after_s

    def on_bad_data(self) -> None:
        self.bad_data += 1

    def on_rx_bytes(self, t_s: float, n: int) -> None:
        self._rx.add(t_s, n)

    def on_tx_bytes(self, t_s: float, n: int) -> None:
        self._tx.add(t_s, n)

    def on_rtt(self, rtt_s: float) -> None:
        self._rtts.append(rtt_s)

    def rx_bytes_per_s(self, t_s: float) -> float:
        return self._rx.rate(t_s)

    def tx_bytes_per_s(self, t_s: float) -> float:
        return self._tx.rate(t_s)

    def report(self, t_s: float) -> LinkReport:
        received = sum(s.received for s in self.streams.values())
        lost = sum(s.lost for s in self.streams.values())
        rx, tx = self._rx.rate(t_s), self._tx.rate(t_s)
        budget = self.budget_bytes_per_s
        rtts = list(self._rtts)
        return LinkReport(
            received=received, lost=lost,
            duplicates=sum(s.duplicates for s in self.streams.values()),
            late=sum(s.late for s in self.streams.values()),
            loss_fraction=lost / (received + lost) if received + lost else 0.0,
            rx_bytes_per_s=rx, tx_bytes_per_s=tx, budget_bytes_per_s=budget,
            rx_utilisation=rx / budget, tx_utilisation=tx / budget,
            rtt_last_s=rtts[-1] if rtts else None,
            rtt_min_s=min(rtts) if rtts else None,
            rtt_median_s=statistics.median(rtts) if rtts else None,
            bad_data=self.bad_data,
            streams={k: dataclasses.replace(v, arrivals=collections.deque(v.arrivals, maxlen=RATE_PACKETS))
                     for k, v in self.streams.items()},
            silence_s=self.silence_s(t_s), link_lost=self.link_lost(t_s))
