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


def metrics(rows: list[dict], failure_speed_m_s: float, drift_weight: float) -> dict:
    """``{missions, failures, success_rate, p95_touchdown_m_s, median_touchdown_m_s,
    median_hover_drift_m, objective}`` of one trial's (or one judgement's) rows."""
    if not rows:
        raise ValueError("no mission rows to score")
    speeds, drifts, failures = [], [], 0
    for r in rows:
        speed = _num(r.get("touchdown_rel_speed_m_s"))
        ok = r.get("status") == "ok" and bool(r.get("touched_down")) and speed is not None
        if r.get("mission_kind") == "hover":
            ok = r.get("status") == "ok" and _num(r.get("hover_drift_m")) is not None
            speed = 0.0 if ok else None
        if not ok:
            failures += 1
        speeds.append(speed if ok else failure_speed_m_s)
        drift = _num(r.get("hover_drift_m"))
        if drift is not None:
            drifts.append(drift)
    p95 = float(np.percentile(speeds, 95))
    drift = float(np.median(drifts)) if drifts else 0.0
    return {"missions": len(rows), "failures": failures,
            "success_rate": 1.0 - failures / len(rows),
            "p95_touchdown_m_s": p95, "median_touchdown_m_s": float(np.median(speeds)),
            "median_hover_drift_m": drift,
            "objective": p95 + drift_weight * drift}
