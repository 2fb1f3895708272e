"""What happened at each frame: a bounded ring of rows and whole-flight counts."""
from __future__ import annotations

import collections

FLIGHT_LOG_ROWS = 1500   # rows a flight keeps by default: the last 60 s at 25 Hz


class FlightLog:
    """The last ``keep`` rows (a ring, so a flight of any length holds at most
    ``keep`` of them; ``keep=None`` keeps every row, for a bounded flight whose
    rows are compared, e.g. ``groundstation sitl``), and counts over the whole
    flight kept as it goes.  A row a step that must outlive the ring streams to
    disk (``groundstation.record``)."""

    def __init__(self, keep: int | None = FLIGHT_LOG_ROWS):
        if keep is not None and keep < 1:
            raise ValueError(f"keep must be at least 1 or None, got {keep}")
        self.keep = keep
        self.rows: collections.deque | list = [] if keep is None else collections.deque(maxlen=keep)
        self.phases: list = []
        self.steps = 0               # rows added since the start, kept or not
        self.frames = 0              # of them, steps with a frame
        self.flow_valid_frames = 0   # of them, steps with valid flow

    def add(self, row: dict) -> None:
        self.rows.append(row)
        self.steps += 1
        if row.get("latency_s") is not None:
            self.frames += 1
        if row.get("flow_valid"):
            self.flow_valid_frames += 1
