"""Figures 3.6/3.7 of the thesis: magnetometer cross-sections before and after calibration.

Top row: the raw readings ``m~`` in the x-y, x-z and y-z planes; bottom row:
the corrected field ``K_m^-1 (m~ - xi)`` (3.2).  Each panel has the circle of
radius ``|m_I|`` about the origin, where calibrated readings must lie (3.3),
so a reader sees the offset (an off-centre cloud) and the scale errors (a
cloud inside the circle, or an ellipse) at a glance.  PNG, matplotlib's Agg
backend (no display needed).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from flightmath import atomic_file

_PLANES = ((0, 1), (0, 2), (1, 2))
_AXES = "xyz"


def plot_calibration(raw, corrected, field_gauss: float, path, title: str = "") -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    raw, corrected = np.asarray(raw, float), np.asarray(corrected, float)
    lim = 1.15 * max(float(np.max(np.abs(raw))), float(np.max(np.abs(corrected))), field_gauss)
    fig, axes = plt.subplots(2, 3, figsize=(12, 8), constrained_layout=True)
    circle = np.linspace(0, 2 * np.pi, 361)
    for row, (data, label) in enumerate(((raw, "uncalibrated"), (corrected, "calibrated (3.2)"))):
        for col, (i, j) in enumerate(_PLANES):
            ax = axes[row, col]
            ax.plot(data[:, i], data[:, j], ".", ms=2, alpha=0.5)
            ax.plot(field_gauss * np.cos(circle), field_gauss * np.sin(circle), "k--", lw=0.8,
                    label=f"|m_I| = {field_gauss:.3f} G")
            ax.axhline(0, color="0.7", lw=0.5)
            ax.axvline(0, color="0.7", lw=0.5)
            ax.set_xlim(-lim, lim)
            ax.set_ylim(-lim, lim)
            ax.set_aspect("equal")
            ax.set_xlabel(f"m{_AXES[i]} (G)")
            ax.set_ylabel(f"m{_AXES[j]} (G)")
            ax.set_title(f"{label}: {_AXES[i]}-{_AXES[j]}")
    axes[0, 0].legend(loc="upper right", fontsize=8)
    if title:
        fig.suptitle(title)
    out = atomic_file.write_via(path, lambda f: fig.savefig(f, format="png", dpi=100))
    plt.close(fig)
    return out
