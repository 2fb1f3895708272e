"""Landed, as far as the firmware can tell, and LAND's disarm on touchdown.

The gear is on the deck when the height estimate is below
``land.touchdown_height_m`` and the vehicle is not moving vertically; in LAND,
that for ``land.touchdown_hold_s`` in a row disarms (ArduCopter's land detector).
"""
from __future__ import annotations

from .altitude import HeightEstimate
from .config import LandParams

STILL_CLIMB_M_S = 0.15      # a climb rate below this is "not moving vertically"


def on_the_deck(height: HeightEstimate, params: LandParams) -> bool:
    return height.height_m < params.touchdown_height_m and abs(height.climb_rate_m_s) < STILL_CLIMB_M_S


def land_detector(held_s: float, height: HeightEstimate, params: LandParams,
                  dt: float) -> tuple[float, bool]:
    """The new touchdown time and whether to disarm (LAND, armed: the caller checks)."""
    held_s = held_s + dt if on_the_deck(height, params) else 0.0
    return held_s, held_s >= params.touchdown_hold_s
