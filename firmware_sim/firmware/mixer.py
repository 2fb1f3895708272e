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

import math
from typing import NamedTuple

import numpy as np

from flightmath._jit import njit

from flightmath.vehicle import Vehicle, mixer_matrix, pwm_from_omega


class MixResult(NamedTuple):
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
        out = np.empty(4)
        rp_scale, yaw_scale = _mix(float(torque_n_m[0]), float(torque_n_m[1]), float(torque_n_m[2]),
                                   float(thrust_n), self.M_inv, self._w2_max, out)
        return MixResult(out, rp_scale, yaw_scale, float(self._b * out.sum()))

    def pwm_us(self, omega_sq) -> tuple[int, ...]:
        """ESC pulse widths per (4.15)."""
        return pwm_from_omega([math.sqrt(max(w2, 0.0)) for w2 in omega_sq], self.vehicle.rotors)


@njit(cache=True)
def _mix(tau1, tau2, tau3, thrust, mi, top, out):
    """Priority mixing into ``out`` (w^2 per rotor); returns (rp_scale, yaw_scale)."""
    rp = np.empty(4)
    for i in range(4):
        rp[i] = mi[i, 0] * tau1 + mi[i, 1] * tau2
    rp_scale = 1.0
    spread = rp.max() - rp.min()
    if spread > top:  # 1. roll/pitch alone do not fit: scale both, direction kept
        rp_scale = top / spread
        for i in range(4):
            rp[i] *= rp_scale
    # 2. collective as close to the demand as roll/pitch allow
    coll = min(max(thrust * mi[0, 3], -rp.min()), top - rp.max())  # T/4b
    # 3. the largest share of yaw that still fits on every rotor
    yaw_scale = 1.0
    for i in range(4):
        y = mi[i, 2] * tau3
        base = rp[i] + coll
        if y > 1e-9:
            yaw_scale = min(yaw_scale, (top - base) / y)
        elif y < -1e-9:
            yaw_scale = min(yaw_scale, -base / y)
    yaw_scale = max(0.0, yaw_scale)
    for i in range(4):
        out[i] = min(max(rp[i] + coll + yaw_scale * mi[i, 2] * tau3, 0.0), top)  # clip: rounding only
    return rp_scale, yaw_scale
