"""Failsafes, as ArduCopter has them: a link goes quiet, the vehicle does something safe.

* Setpoint timeout: in GUIDED_NOGPS a setpoint older than
  ``failsafe.setpoint_timeout_s`` -> level, ALT_HOLD, hands off (the ground
  station's loop has stopped; hold the sonar height until someone decides).
* Ground station lost: armed, heartbeats once seen and then silent for
  ``failsafe.gcs_timeout_s`` -> LAND.
* RC lost: no receiver frame for :data:`RC_LOSS_TIMEOUT_S` and no live
  override -> the sticks read hands-off (``sensors.read_rc``).

Neither mode failsafe returns to the earlier mode by itself.
"""
from __future__ import annotations

from typing import NamedTuple

from .config import MODE_ALT_HOLD, MODE_GUIDED_NOGPS, MODE_LAND, FailsafeParams

# ArduCopter's radio failsafe (radio.cpp, FS_RADIO_TIMEOUT_MS = 500): no RC
# frame for this long is a lost transmitter.  Also the RC health limit.
RC_LOSS_TIMEOUT_S = 0.5


class Failsafe(NamedTuple):
    """One failsafe that fired: the mode it sets, whether it holds hands-off, what it says."""
    mode: int
    hands_off: bool
    text: str


def rc_lost(tick: int, last_rc_tick: int, dt: float) -> bool:
    return (tick - last_rc_tick) * dt > RC_LOSS_TIMEOUT_S


def check(armed: bool, mode: int, tick: int, setpoint_tick: int, gcs_tick: int | None,
          dt: float, params: FailsafeParams) -> tuple[Failsafe, ...]:
    """The failsafes that fire this tick, in the order they act."""
    fired = ()
    if (armed and mode == MODE_GUIDED_NOGPS
            and (tick - setpoint_tick) * dt > params.setpoint_timeout_s):
        fired += (Failsafe(MODE_ALT_HOLD, True, "Failsafe: setpoint timeout, level and ALT_HOLD"),)
        mode = MODE_ALT_HOLD
    if (armed and gcs_tick is not None and mode != MODE_LAND
            and (tick - gcs_tick) * dt > params.gcs_timeout_s):
        fired += (Failsafe(MODE_LAND, False, "Failsafe: ground station lost, LAND"),)
    return fired
