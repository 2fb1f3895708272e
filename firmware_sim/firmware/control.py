"""Stages 4 and 5: :class:`Setpoint` -> :class:`Control` -> :class:`Outputs`.

Control is the quaternion attitude law (4.10) on the estimate and the
measured rates; Outputs is the mixer (the true inverse of (4.13), with
priorities) and the ESC pulse widths (4.15), or idle pulses when disarmed.
Neither stage has state of its own.
"""
from __future__ import annotations

from flightmath.vehicle import Vehicle

from .attitude import AttitudeGains, attitude_torque
from .mixer import Mixer
from .records import Control, Estimate, Outputs, Readings, Setpoint


def control(sp: Setpoint, est: Estimate, r: Readings, gains: AttitudeGains) -> Control:
    torque = attitude_torque(sp.q_desired, est.q, r.gyro_rad_s, est.bias_rad_s, gains)  # (4.10)
    return Control(torque, sp.thrust_n)


def outputs(c: Control, armed: bool, mixer: Mixer, vehicle: Vehicle) -> Outputs:
    if not armed:
        return Outputs((vehicle.rotors.pwm_min_us,) * 4, 0.0, False)
    mix = mixer.mix(c.torque_n_m, c.thrust_n)
    return Outputs(mixer.pwm_us(mix.omega_sq), mix.thrust_n, mix.saturated)
