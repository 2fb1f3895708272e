"""Stage 2: :class:`Readings` -> :class:`Estimate` (attitude observer, then height).

The observer (``observer.py``: (4.1) or (4.2-4.7)) turns gyro, accelerometer and
compass into the attitude; the height filter (``altitude.py``) predicts with the
vertical acceleration that attitude implies and corrects with the sonar range
when one was read this tick.
"""
from __future__ import annotations

from typing import NamedTuple

from flightmath.quaternion import to_matrix

from .altitude import AltitudeParams, HeightEstimate, correct_height, predict_height, vertical_accel_up
from .observer import Observer, ObserverState
from .records import Estimate, Readings

MIN_BEAM_COS = 0.5       # beyond 60 deg of tilt the range is not turned into a height any further
MAX_SONAR_GAP_S = 0.2    # the first range after a dropout is weighted as if this late, no later


class EstimatorState(NamedTuple):
    attitude: ObserverState
    height: HeightEstimate

    @classmethod
    def boot(cls) -> EstimatorState:
        return cls(ObserverState(), HeightEstimate())


def estimate(r: Readings, st: EstimatorState, observer: Observer, params: AltitudeParams,
             dt: float) -> tuple[Estimate, EstimatorState]:
    attitude = observer.step(st.attitude, r.gyro_rad_s, r.accel_m_s2, r.mag_gauss, dt)
    rot = to_matrix(attitude.q)
    height = predict_height(st.height, vertical_accel_up(rot, r.accel_m_s2), dt)
    if r.sonar_m is not None:
        # The beam is along body z; its range times R33 is the vertical height.
        h = r.sonar_m * max(rot[2, 2], MIN_BEAM_COS)
        height = correct_height(height, h, min(r.sonar_dt_s, MAX_SONAR_GAP_S), params)
    return Estimate(attitude, height, rot), EstimatorState(attitude, height)
