"""Reading a Rerun .rrd back for tests: ``rerun.chunk.RrdReader`` (the 0.46 reader; there is
no ``rerun.dataframe`` in this version), chunk by chunk as arrow record batches.

Shared by test_rerun_log.py, test_replay_flight.py and test_mission_sitl.py.
"""
from __future__ import annotations

import pyarrow as pa
from rerun.chunk import RrdReader

from groundstation.telemetry.rerun_log import TIMELINE


def read_rrd(path):
    """``{entity_path: [(t_s or None for static, {component: value}), ...]}`` sorted by time.

    Vehicle time is read as integer nanoseconds so seconds are checked exactly."""
    out = {}
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if n != "rerun.controls.RowId"]
        if TIMELINE in names:
            assert batch.schema.field(TIMELINE).type == pa.duration("ns")
            times = [ns / 1e9 for ns in batch.column(TIMELINE).cast(pa.int64()).to_pylist()]
        else:
            times = [None] * batch.num_rows
        cols = {n: batch.column(n).to_pylist() for n in names if n != TIMELINE}
        for i, t in enumerate(times):
            out.setdefault(chunk.entity_path, []).append(
                (t, {n: v[i] for n, v in cols.items() if v[i] is not None}))
    for rows in out.values():
        rows.sort(key=lambda r: -1.0 if r[0] is None else r[0])
    return out


def values(rec, entity, component, static=False):
    """``{t_s: value}`` of one component (the first instance for scalars)."""
    return {t: row[component] for t, row in rec["/" + entity]
            if component in row and (t is None) == static}


def scalars(rec, entity):
    return {round(t, 9): v[0] for t, v in values(rec, entity, "Scalars:scalars").items()}
