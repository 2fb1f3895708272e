"""What one firmware tick's stages hand each other: immutable records.

    Readings -> Estimate -> Setpoint -> Control -> Outputs

Each stage (``sensors.py``, ``estimate.py``, ``setpoint.py``, ``control.py``)
is a function of the records before it and of its own state object, and returns
its record with its new state; ``loop.py`` composes them in Crazyflie's order.
A record is immutable, so no stage can change what an earlier one said.  Records
and states are NamedTuples, not frozen dataclasses: a frozen dataclass's
``__init__`` sets each field through ``object.__setattr__`` (~0.3 us a field
here), which for the ~60 fields built each tick was ~18 us, 12-15 % of the tick.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .altitude import HeightEstimate
from .arming import Health
from .observer import ObserverState
from .sticks import Sticks


class Readings(NamedTuple):
    """What the drivers made of the pins this tick, in SI (``sensors.read_sensors``)."""
    tick: int
    gyro_rad_s: np.ndarray        # averaged over the tick's samples, boot offset removed
    accel_m_s2: np.ndarray        # specific force, body FRD
    mag_gauss: np.ndarray         # calibrated (3.2); the last good sample
    mag_new: bool                 # a good compass sample was read this tick
    sonar_m: float | None         # a range read this tick (along body z), else None
    sonar_dt_s: float             # since the previous range (when sonar_m is not None)
    sticks: Sticks                # receiver, or RC override where set
    mode_switch_us: int | None    # channel 5, None when absent
    health: Health


class Estimate(NamedTuple):
    """Attitude and height, after this tick's observer step and sonar fusion."""
    attitude: ObserverState       # q (body -> NED), gyro bias
    height: HeightEstimate
    rot: np.ndarray               # R(q), body -> NED

    @property
    def q(self) -> np.ndarray:
        return self.attitude.q

    @property
    def bias_rad_s(self) -> np.ndarray:
        return self.attitude.bias_rad_s

    @property
    def r33(self) -> float:
        """cos(roll) cos(pitch): the vertical part of the thrust axis (2.21)."""
        return self.rot[2, 2]


class Setpoint(NamedTuple):
    """Desired attitude (within ANGLE_MAX) and collective thrust for the active mode."""
    q_desired: np.ndarray
    thrust_n: float


class Control(NamedTuple):
    """Body torque of the attitude law (4.10) and the collective thrust demanded."""
    torque_n_m: np.ndarray
    thrust_n: float


class Outputs(NamedTuple):
    """ESC pulse widths, and what the mixer made of the demand."""
    pwm_us: tuple[int, int, int, int]
    thrust_n: float               # collective actually produced (0 disarmed)
    saturated: bool


class TickRecords(NamedTuple):
    """The five records of the last tick (``Firmware.last``), for tests and logs."""
    readings: Readings
    estimate: Estimate
    setpoint: Setpoint
    control: Control
    outputs: Outputs
