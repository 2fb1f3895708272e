"""Magnetometer distortion model of thesis 3.2.2, shared by the world and the firmware.

(3.1): ``m~ = K_m m + b_m`` with the lower-triangular

    K_m = [[E1,                  0,           0                 ],
           [E2 sin r1,           E2 cos r1,   0                 ],
           [E3 sin r2 cos r3,    E3 sin r3,   E3 cos r2 cos r3  ]]

(``E`` scale errors, ``rho`` misalignments in rad) and ``b_m = xi`` (hard-iron
offset, gauss).  (3.2) inverts it: ``m = K_m^-1 (m~ - b_m)``.  ``E = 1, rho = 0``
gives ``K_m = I``: hard-iron-only calibration.

All functions broadcast over leading axes: ``m`` may be ``(3,)`` or ``(N, 3)``.
"""
from __future__ import annotations

import numpy as np

# Earth field at Thunder Bay, NED, gauss (thesis 3.2.2, from IGRF/WMM).
THUNDER_BAY_FIELD_NED_GAUSS = (0.15550, -0.01036, 0.54601)


def soft_iron_matrix(e, rho) -> np.ndarray:
    """``K_m`` of (3.1) from scale errors ``e`` (3,) and misalignments ``rho`` (3,) rad."""
    e1, e2, e3 = (float(v) for v in e)
    r1, r2, r3 = (float(v) for v in rho)
    return np.array([
        [e1, 0.0, 0.0],
        [e2 * np.sin(r1), e2 * np.cos(r1), 0.0],
        [e3 * np.sin(r2) * np.cos(r3), e3 * np.sin(r3), e3 * np.cos(r2) * np.cos(r3)],
    ])


def distort(m, k, b) -> np.ndarray:
    """(3.1): what the sensor reads, ``K m + b``, for true field(s) ``m``."""
    return np.asarray(m, dtype=float) @ np.asarray(k, dtype=float).T + np.asarray(b, dtype=float)


def correct(m_tilde, k, b) -> np.ndarray:
    """(3.2): the true field ``K^-1 (m~ - b)`` from reading(s) ``m_tilde``."""
    d = np.asarray(m_tilde, dtype=float) - np.asarray(b, dtype=float)
    # Solve rather than invert: K is triangular and well conditioned, but this
    # also works for any invertible K a calibration fit returns.
    return np.linalg.solve(np.asarray(k, dtype=float), d.T).T


# ----------------------------------------------------------------- the calibration as parameters
# One definition for both sides: the firmware's parameter table and the ground station's
# collector and fit check.  Fields as firmware.toml's [mag_calibration] names them.
CALIBRATION_FIELDS = ("scale", "misalignment_rad", "offset_gauss")
# The vehicle parameters that carry them, per axis X, Y, Z: E (scale), rho (rad), xi (gauss).
CALIBRATION_PARAMS: dict[str, tuple[str, str, str]] = {
    field: tuple(f"MAGCAL_{sym}_{axis}" for axis in "XYZ")
    for field, sym in zip(CALIBRATION_FIELDS, ("E", "RHO", "XI"))}
# What a calibration may hold, as flightmath.params.spec bounds (gt/ge, le/lt): a scale
# near 0 would make K_m singular; beyond these the fit is degenerate, not a magnetometer.
CALIBRATION_LIMITS: dict[str, dict[str, float]] = {
    "scale": {"gt": 0.1, "le": 10.0},
    "misalignment_rad": {"ge": -0.5, "le": 0.5},
    "offset_gauss": {"ge": -2.0, "le": 2.0},
}


def calibration_limit_problem(field: str, value: float) -> str | None:
    """Why ``value`` may not be ``field``'s (e.g. ``"outside (0.1, 10]"``), or None."""
    lim = CALIBRATION_LIMITS[field]
    lo_open, lo = ("gt" in lim), lim.get("gt", lim.get("ge"))
    hi_open, hi = ("lt" in lim), lim.get("lt", lim.get("le"))
    ok = ((value > lo) if lo_open else (value >= lo)) and ((value < hi) if hi_open else (value <= hi))
    if ok:
        return None
    return f"outside {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
