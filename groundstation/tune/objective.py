"""A trial's score from its missions' rows (pure).

Every mission counts: one that did not land softly enough to count (not touched
down, or the row failed) enters the touchdown-speed distribution as
``failure_speed_m_s``, so a gain set cannot look good by failing its hard
missions.  The objective is the 95th percentile of that distribution (numpy's
linear interpolation) plus ``drift_weight`` times the median hover drift.
"""
from __future__ import annotations

import math

import numpy as np


def _num(v) -> float | None:
    return float(v) if v is not None and math.isfinite(float(v)) else None


def speeds(rows: list[dict], failure_speed_m_s: float) -> tuple[list[float], int]:
    """Each mission's touchdown speed as the objective counts it (a failure at
    ``failure_speed_m_s``; a hover that held counts 0), and the number of failures."""
    out, failures = [], 0
    for r in rows:
        if r.get("mission_kind") == "hover":
            ok, speed = r.get("status") == "ok" and _num(r.get("hover_drift_m")) is not None, 0.0
        else:
            speed = _num(r.get("touchdown_rel_speed_m_s"))
            ok = (r.get("status") == "ok" and bool(r.get("touched_down")) and speed is not None
                  and r.get("on_deck") is not False)      # not on the floor beside the deck
        failures += not ok
        out.append(speed if ok else failure_speed_m_s)
    return out, failures


def metrics(rows: list[dict], failure_speed_m_s: float, drift_weight: float) -> dict:
    """``{missions, failures, success_rate, p95_touchdown_m_s, median_touchdown_m_s,
    median_hover_drift_m, objective}`` of one trial's (or one judgement's) rows."""
    if not rows:
        raise ValueError("no mission rows to score")
    counted, failures = speeds(rows, failure_speed_m_s)
    drifts = [d for d in (_num(r.get("hover_drift_m")) for r in rows) if d is not None]
    p95 = float(np.percentile(counted, 95))
    drift = float(np.median(drifts)) if drifts else 0.0
    return {"missions": len(rows), "failures": failures,
            "success_rate": 1.0 - failures / len(rows),
            "p95_touchdown_m_s": p95, "median_touchdown_m_s": float(np.median(counted)),
            "median_hover_drift_m": drift,
            "objective": p95 + drift_weight * drift}
