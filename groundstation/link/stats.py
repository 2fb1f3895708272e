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
a short one modulo 256, so a long outage is under-counted; ``received`` and
``lost`` are the numbers mavlink's ``mavloss`` would give for short gaps.

Throughput.  Bytes each way in the last ``window_s`` seconds divided by
``window_s`` (so it reads low during the first window), against the serial
budget ``baud / 10`` bytes per second (8N1 framing: 10 bits a byte).
"""
from __future__ import annotations

import collections
import dataclasses
import statistics


@dataclasses.dataclass
class StreamLoss:
    last_seq: int
    received: int = 1
    lost: int = 0
    duplicates: int = 0
    late: int = 0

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

    def summary(self) -> str:
        rtt = "-" if self.rtt_median_s is None else f"{self.rtt_median_s * 1e3:.1f} ms"
        return (f"loss {100 * self.loss_fraction:.1f}% ({self.lost}/{self.received + self.lost}), "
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
                 rtt_samples: int = 32):
        if not 0 <= reorder_window < 128:
            raise ValueError(f"reorder_window must be in 0..127, got {reorder_window}")
        self.baud = baud
        self.reorder_window = reorder_window
        self.streams: dict[tuple[int, int], StreamLoss] = {}
        self._rx, self._tx = _Window(window_s), _Window(window_s)
        self._rtts = collections.deque(maxlen=rtt_samples)
        self.bad_data = 0

    @property
    def budget_bytes_per_s(self) -> float:
        return self.baud / 10.0

    def on_packet(self, sysid: int, compid: int, seq: int) -> None:
        key = (sysid, compid)
        s = self.streams.get(key)
        if s is None:
            self.streams[key] = StreamLoss(last_seq=seq)
            return
        d = (seq - s.last_seq) % 256
        if d == 0:
            s.duplicates += 1
        elif d >= 256 - self.reorder_window:
            s.late += 1
        else:
            s.lost += d - 1
            s.received += 1
            s.last_seq = seq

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
            streams={k: dataclasses.replace(v) for k, v in self.streams.items()})
