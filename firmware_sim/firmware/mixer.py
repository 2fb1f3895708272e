"""Torque and thrust to rotor speeds: the true inverse of (4.13), with priorities.

``[tau1, tau2, tau3, T] = M [w1^2, w2^2, w3^2, w4^2]`` (4.13), whose inverse is

    w1^2 = T/4b + tau2/2db + tau3/4k      w2^2 = T/4b + tau1/2db - tau3/4k
    w3^2 = T/4b - tau2/2db + tau3/4k      w4^2 = T/4b - tau1/2db - tau3/4k

(the thesis's printed (4.14), with its 1/9, 2/b, 4/db and 2/k, is not the
inverse; see DESIGN.md section 5).

Rotor speeds live in ``[0, w_max]``.  When a demand does not fit, it is cut in
this order, so that the vehicle stays upright first:

1. roll and pitch are kept whole if they fit at all; if their spread alone
   exceeds the range, both are scaled by one factor (direction kept);
2. collective thrust is moved as little as possible to make room for them;
3. yaw gets whatever is left, scaled by one factor in ``[0, 1]``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flightmath.vehicle import Vehicle, mixer_matrix, pwm_from_omega


@dataclass(frozen=True)
class MixResult:
    omega_sq: np.ndarray        # (4,) rad^2/s^2, inside [0, w_max^2]
    rp_scale: float             # 1.0 when roll/pitch were not cut
    yaw_scale: float            # 1.0 when yaw was not cut
    thrust_n: float             # collective actually produced

    @property
    def saturated(self) -> bool:
        return self.rp_scale < 1.0 or self.yaw_scale < 1.0


class Mixer:
    def __init__(self, vehicle: Vehicle):
        self.vehicle = vehicle
        self.M = mixer_matrix(vehicle)
        d, b, k = vehicle.airframe.arm_length_m, vehicle.rotors.thrust_coeff, vehicle.rotors.torque_coeff
        self.M_inv = np.array([[0.0, 1 / (2 * d * b), 1 / (4 * k), 1 / (4 * b)],
                               [1 / (2 * d * b), 0.0, -1 / (4 * k), 1 / (4 * b)],
                               [0.0, -1 / (2 * d * b), 1 / (4 * k), 1 / (4 * b)],
                               [-1 / (2 * d * b), 0.0, -1 / (4 * k), 1 / (4 * b)]])
        self._w2_max = vehicle.rotors.omega_max_rad_s ** 2
        self._b = b

    def mix(self, torque_n_m, thrust_n: float) -> MixResult:
        tau = np.asarray(torque_n_m, dtype=float)
        mi = self.M_inv
        rp = mi[:, 0] * tau[0] + mi[:, 1] * tau[1]
        yaw = mi[:, 2] * tau[2]
        top = self._w2_max
        rp_scale = 1.0
        spread = rp.max() - rp.min()
        if spread > top:
            rp_scale = top / spread
            rp = rp * rp_scale
        coll = thrust_n / (4.0 * self._b)
        coll = min(max(coll, -rp.min()), top - rp.max())
        base = rp + coll
        # Largest lambda in [0, 1] with 0 <= base + lambda yaw <= top on every rotor.
        yaw_scale = 1.0
        for i in range(4):
            if yaw[i] > 1e-9:
                yaw_scale = min(yaw_scale, (top - base[i]) / yaw[i])
            elif yaw[i] < -1e-9:
                yaw_scale = min(yaw_scale, -base[i] / yaw[i])
        yaw_scale = max(0.0, yaw_scale)
        w2 = np.clip(base + yaw_scale * yaw, 0.0, top)  # clip only removes rounding
        return MixResult(w2, rp_scale, yaw_scale, float(self._b * w2.sum()))

    def pwm_us(self, omega_sq) -> np.ndarray:
        """ESC pulse widths per (4.15)."""
        return pwm_from_omega(np.sqrt(np.maximum(omega_sq, 0.0)), self.vehicle.rotors)
