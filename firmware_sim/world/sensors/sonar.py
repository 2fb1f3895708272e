"""Maxbotix LV-EZ0 sonar looking down along body +z (thesis 3.1.4).

Every reading cycle (49 ms, datasheet):

    d     = nearest surface point inside the beam (see below), metres
    in    = round(d / 0.0254 + noise_in), clamped to [6, 254]

* Below 6 in: the EZ0 datasheet states that objects from 0 to 6 inches range
  as 6 inches, hence the lower clamp (applied after the noise: a reading is
  never below 6).  Beyond 254 in, or no surface at all (non-finite range,
  or the sonar pointing at or above the horizon), it reads 254.
* Beam: ``truth.range_down_m`` is measured along body +z.  Over a horizontal
  surface at perpendicular distance ``h = r cos(theta)`` (``theta`` the tilt
  of body z from the vertical), the first echo comes from the nearest point
  inside the beam cone of half-angle ``beta``: ``h`` itself while
  ``theta <= beta``, otherwise the cone edge nearest the vertical, at
  ``h / cos(theta - beta)``.  ``beta = 0`` reads along the axis (``d = r``).
  The surface is assumed horizontal (the landing platform is level); a tilted
  platform would need its normal here.
"""
from __future__ import annotations

import math

import numpy as np

from firmware_sim.hal import INCH_M, SONAR_MAX_IN, SONAR_MIN_IN, SonarSample
from firmware_sim.world.truth import TruthBlock

from .config import SonarConfig
from .schedule import PeriodicSchedule

NOISE_BLOCK_ROWS = 1024


def beam_range_m(range_axis_m: float, cos_tilt: float, beam_half_angle_rad: float) -> float:
    """Distance to the nearest point of a horizontal plane inside the beam cone."""
    if not math.isfinite(range_axis_m) or cos_tilt <= 0.0:
        return math.inf
    tilt = math.acos(min(1.0, cos_tilt))
    h = range_axis_m * cos_tilt
    return h / math.cos(max(0.0, tilt - beam_half_angle_rad))


class Sonar:
    """The EZ0: a whole-inch :class:`SonarSample` every ~49 ms, ``None`` in between."""

    def __init__(self, params: SonarConfig, rng: np.random.Generator):
        self.params = params
        self._rng = rng
        self._noise_in = params.noise_std_m / INCH_M
        self._schedule = PeriodicSchedule(params.period_s)
        self._noise = np.empty(0)
        self._noise_pos = 0

    def sample(self, truth: TruthBlock) -> SonarSample | None:
        row = self._schedule.due_row(truth.t_s)
        if row < 0:
            return None
        q = truth.q[row]
        qx, qy = float(q[1]), float(q[2])
        cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)  # R(q)[2, 2] = e3 . R e3
        d_m = beam_range_m(float(truth.range_down_m[row]), cos_tilt,
                           self.params.beam_half_angle_rad)
        if self._noise_pos >= self._noise.shape[0]:
            self._noise = self._rng.standard_normal(NOISE_BLOCK_ROWS)
            self._noise_pos = 0
        noise = float(self._noise[self._noise_pos])
        self._noise_pos += 1
        if math.isfinite(d_m):
            reading = math.floor(d_m / INCH_M + self._noise_in * noise + 0.5)
            range_in = int(min(max(reading, SONAR_MIN_IN), SONAR_MAX_IN))
        else:
            range_in = SONAR_MAX_IN
        return SonarSample(int(round(float(truth.t_s[row]) * 1e6)), range_in)
