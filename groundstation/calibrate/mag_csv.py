"""Magnetometer samples as CSV, as the thesis logged them (3.2.2): ``mx,my,mz`` in gauss.

One header line ``mx,my,mz``, then one reading per line.  A log with more
columns is read too when its header (the first line that is not a ``#``
comment) names ``mx``, ``my`` and ``mz`` among them, e.g. an IMU's
``ax,ay,az,mx,my,mz``: real loggers write all their sensors to one file.
Reading is strict: a line with the wrong number of columns, a value that is not
a number, or a NaN/inf is refused with the file and line number, so a truncated
or mangled log never turns silently into a calibration.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from flightmath import atomic_file

from .mag import CalibrationError

HEADER = "mx,my,mz"


class SampleFileError(CalibrationError):
    """A sample file is malformed; the message names the file and the line."""


def read_samples(path) -> np.ndarray:
    """``(N, 3)`` readings in gauss from a CSV file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SampleFileError(f"{path}: file not found") from None
    except UnicodeDecodeError as exc:
        raise SampleFileError(f"{path}: not a text file ({exc})") from None
    rows = []
    columns, width, first = [0, 1, 2], 3, True
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        cells = [c.strip() for c in line.split(",")]
        if first:
            first = False
            names = [c.lower() for c in cells]
            if all(n in names for n in HEADER.split(",")):
                if len(set(names)) != len(names):
                    raise SampleFileError(f"{path}: line {lineno}: a column name is repeated: "
                                          f"{line[:60]!r}")
                columns = [names.index(n) for n in HEADER.split(",")]
                width = len(names)
                continue
        if len(cells) != width:
            raise SampleFileError(f"{path}: line {lineno}: expected {width} columns "
                                  f"({'mx,my,mz' if width == 3 else 'as the header'}), "
                                  f"got {len(cells)}: {line[:60]!r}")
        try:
            values = [float(cells[i]) for i in columns]
        except ValueError:
            raise SampleFileError(f"{path}: line {lineno}: not a number: {line[:60]!r}") from None
        if not all(math.isfinite(v) for v in values):
            raise SampleFileError(f"{path}: line {lineno}: not a finite number: {line[:60]!r}")
        rows.append(values)
    if not rows:
        raise SampleFileError(f"{path}: no samples")
    return np.array(rows, dtype=float)


def write_samples(path, samples) -> None:
    """Write readings atomically (a crash never leaves half a file)."""
    m = np.asarray(samples, dtype=float).reshape(-1, 3)
    body = "\n".join(f"{x:.6f},{y:.6f},{z:.6f}" for x, y, z in m)
    atomic_file.write_text(path, f"{HEADER}\n{body}\n")
