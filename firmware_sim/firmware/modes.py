"""Flight modes: the RC mode switch, and what entering a mode resets.

The switch (channel 5) has ArduCopter's six PWM bands, mapped to modes by
``flight_modes`` (FLTMODE1..6).  A switch position counts only when it moves,
as in ArduCopter: a ground-station mode change holds until then.

Entering a mode (ArduCopter's ``set_mode``):

* ALT_HOLD or LAND: the height target is the present height; the hold's
  integrator starts from zero.
* GUIDED_NOGPS: until the first setpoint, level at the present heading and
  the present thrust; the setpoint timeout starts now.
* any change: the touchdown timer restarts.  Any accepted request (even the
  present mode) ends a failsafe's hands-off hold.
"""
from __future__ import annotations

from typing import NamedTuple

from flightmath.quaternion import from_euler

from .altitude import AltitudeHoldState
from .config import MODE_ALT_HOLD, MODE_GUIDED_NOGPS, MODE_LAND, MODE_NAMES, MODE_STABILIZE
from .setpoint import SetpointState, heading_rad

# ArduCopter's six flight-mode PWM bands on channel 5 (upper edges of bands 1-5).
MODE_BANDS_US = (1230, 1360, 1490, 1620, 1749)


class ModeState(NamedTuple):
    mode: int = MODE_STABILIZE
    switch_band: int | None = None    # last seen mode-switch position
    hands_off: bool = False           # a setpoint-timeout failsafe holds level, hands off
    touchdown_s: float = 0.0          # LAND: how long the vehicle has looked landed


def switch_band(us: int) -> int:
    return sum(us > edge for edge in MODE_BANDS_US)


def rc_mode(switch_us: int | None, st: ModeState, flight_modes) -> tuple[int | None, ModeState]:
    """The mode-switch position's mode, only when the switch has moved."""
    if switch_us is None:
        return None, st
    band = switch_band(switch_us)
    if band == st.switch_band:
        return None, st
    return flight_modes[band], ModeState(st.mode, band, st.hands_off, st.touchdown_s)


def set_mode(mode: int, st: ModeState, sp: SetpointState, q, height_m: float, thrust_n: float,
             tick: int) -> tuple[ModeState, SetpointState, str | None] | None:
    """The states after a mode request and what to say; None: no such mode.
    ``q`` and ``height_m`` are the latest estimate, ``thrust_n`` the last tick's collective."""
    if mode not in MODE_NAMES:
        return None
    if mode == st.mode:
        return ModeState(st.mode, st.switch_band, False, st.touchdown_s), sp, None
    if mode in (MODE_ALT_HOLD, MODE_LAND):
        sp = SetpointState(sp.yaw_target_rad, height_m, AltitudeHoldState(),
                           sp.guided_q, sp.guided_thrust_n, sp.guided_tick)
    if mode == MODE_GUIDED_NOGPS:
        sp = SetpointState(sp.yaw_target_rad, sp.height_target_m, sp.alt_hold,
                           from_euler(0.0, 0.0, heading_rad(q)), thrust_n, tick)
    return ModeState(mode, st.switch_band, False, 0.0), sp, f"Mode {MODE_NAMES[mode]}"
