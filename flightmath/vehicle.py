"""The vehicle's physical parameters (thesis 3.1, 4.4), shared by both sides.

Rotor layout, from the mixer (4.12)-(4.13) and the body frame FRD: rotor 1
front (+x), 2 left (-y), 3 back (-x), 4 right (+y), each at ``arm_length_m``
from the centre.  Rotors 1 and 3 (front, back) turn counter-clockwise seen from
above and 2 and 4 clockwise, so a rotor's reactive torque on the body about
``+z`` (down) is ``+kappa w^2`` for 1 and 3, ``-kappa w^2`` for 2 and 4 (2.27).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import spec

GRAVITY_M_S2 = 9.81  # the thesis's value (Table 2.1)

# Rotor spin signs (+1: spin vector along +z body, i.e. clockwise seen from above).
ROTOR_SPIN = np.array([-1.0, 1.0, -1.0, 1.0])


@dataclass(frozen=True)
class Airframe:
    mass_kg: float = spec(gt=0.05, le=50.0, unit="kg", doc="thesis 4.4.1")
    arm_length_m: float = spec(gt=0.02, le=2.0, unit="m", doc="thesis 4.4.2")
    inertia_kg_m2: tuple[float, ...] = spec(length=3, gt=0.0, le=10.0, unit="kg m^2",
                                            doc="diagonal of I_f; not in the thesis (assumed)")
    inertia_is_assumed: bool = spec(True, doc="true while inertia is a guess, not a measurement")
    gear_height_m: float = spec(0.15, gt=0.0, le=1.0, unit="m",
                                doc="landing-gear feet below the centre of mass")
    gear_half_width_m: float = spec(0.18, gt=0.0, le=2.0, unit="m",
                                    doc="feet at (+-w, +-w) in the body x-y plane")


@dataclass(frozen=True)
class Rotors:
    thrust_coeff: float = spec(gt=0.0, le=1e-3, unit="N s^2/rad^2", doc="b, thesis 4.4.3")
    torque_coeff: float = spec(gt=0.0, le=1e-4, unit="N m s^2/rad^2", doc="kappa, thesis 4.4.4")
    omega_max_rad_s: float = spec(gt=10.0, le=10000.0, unit="rad/s",
                                  doc="850 KV x 11.1 V (thesis 3.1.3)")
    rotor_inertia_kg_m2: float = spec(3.0e-5, gt=0.0, le=1e-2, unit="kg m^2",
                                      doc="motor bell + propeller; assumed")
    time_constant_s: float = spec(0.04, gt=0.0, le=1.0, unit="s",
                                  doc="first-order ESC/motor response; assumed")
    pwm_min_us: int = spec(1100, ge=800, le=1500, unit="us", doc="ESC zero (thesis 3.2.1)")
    pwm_max_us: int = spec(1900, ge=1500, le=2200, unit="us", doc="ESC full (thesis 3.2.1)")


@dataclass(frozen=True)
class Vehicle:
    airframe: Airframe
    rotors: Rotors

    @property
    def mass_kg(self) -> float:
        return self.airframe.mass_kg

    @property
    def inertia(self) -> np.ndarray:
        return np.diag(self.airframe.inertia_kg_m2)

    @property
    def max_collective_thrust_n(self) -> float:
        """``4 b w_max^2``: the thrust that a normalised 1.0 setpoint means."""
        return 4.0 * self.rotors.thrust_coeff * self.rotors.omega_max_rad_s ** 2

    @property
    def hover_omega_rad_s(self) -> float:
        """Rotor speed at which ``4 b w^2 = m g`` (4.17)."""
        return math.sqrt(self.mass_kg * GRAVITY_M_S2 / (4.0 * self.rotors.thrust_coeff))

    def __post_init__(self):
        from .params import ConfigError
        if self.rotors.pwm_max_us <= self.rotors.pwm_min_us:
            raise ConfigError("", "rotors.pwm_max_us", "must exceed rotors.pwm_min_us")
        if self.max_collective_thrust_n <= self.mass_kg * GRAVITY_M_S2:
            raise ConfigError("", "rotors.omega_max_rad_s",
                              "4 b w_max^2 cannot lift the mass: the vehicle could never hover")


def mixer_matrix(vehicle: Vehicle) -> np.ndarray:
    """``M`` of (4.13): ``[tau1, tau2, tau3, T] = M [w1^2 .. w4^2]``."""
    d, b, k = vehicle.airframe.arm_length_m, vehicle.rotors.thrust_coeff, vehicle.rotors.torque_coeff
    db = d * b
    return np.array([[0.0, db, 0.0, -db],
                     [db, 0.0, -db, 0.0],
                     [k, -k, k, -k],
                     [b, b, b, b]])


def omega_from_pwm(pwm_us, rotors: Rotors):
    """ESC throttle curve (4.15): ``w = (PWM - PWM_min)/(PWM_max - PWM_min) w_max``,
    clamped to ``[0, w_max]`` as a calibrated ESC saturates."""
    lo, span, top = rotors.pwm_min_us, rotors.pwm_max_us - rotors.pwm_min_us, rotors.omega_max_rad_s
    return np.array([min(max((p - lo) / span, 0.0), 1.0) * top for p in pwm_us])


def pwm_from_omega(omega_rad_s, rotors: Rotors):
    """Inverse of (4.15), rounded to whole microseconds as the APM's timer emits."""
    lo, span, top = rotors.pwm_min_us, rotors.pwm_max_us - rotors.pwm_min_us, rotors.omega_max_rad_s
    return tuple(int(round(lo + min(max(w / top, 0.0), 1.0) * span)) for w in omega_rad_s)
