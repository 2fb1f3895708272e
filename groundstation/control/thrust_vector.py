"""Thrust vector to attitude and thrust setpoint (thesis 4.31, re-derived).

The flow laws give ``u = T R e3`` (N, NED).  Hence ``T_d = |u|`` and the
desired body z axis ``b3 = R(q_d) e3 = u/|u|``.  The heading is held: the
desired body x axis is the requested heading ``(cos psi, sin psi, 0)``
kept in the vertical plane of the heading; ``b2 = b3 x b1``.  Then ``T_d R(q_d) e3 = u``
exactly whenever no clamp acts.  "Heading held" means the Z-Y-X yaw of
``q_d`` is ``psi``: ``b1 = (r x b3)/|r x b3|`` with the horizontal right
vector ``r = (-sin psi, cos psi, 0)``, so ``b1``'s horizontal projection
points along ``psi`` (as PX4's ``bodyzToAttitude``).  (The thesis's printed 4.31 lost its square
root and its matrix; this is the construction it stands for.)

Clamps, in this order: the tilt of ``b3`` from vertical to ``max_tilt``
(thesis 3.2.1: 20 deg indoors) by shrinking the horizontal part of ``u`` and
keeping its vertical part (so altitude is defended first); then ``T_d`` to
``[thrust_min, thrust_max]``.  Which clamps acted is reported, so the flow
laws can stop integrating on those axes (anti-windup).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from flightmath.quaternion import from_matrix


class AttitudeSetpoint(NamedTuple):
    q: np.ndarray                 # body -> NED, scalar first
    thrust_n: float
    tilt_clamped: bool
    thrust_clamped: bool

    @property
    def saturated_axes(self) -> tuple[bool, bool, bool]:
        return (self.tilt_clamped or self.thrust_clamped,
                self.tilt_clamped or self.thrust_clamped, self.thrust_clamped)


def attitude_from_thrust_vector(u_ned, yaw_rad: float, max_tilt_rad: float,
                                thrust_min_n: float, thrust_max_n: float) -> AttitudeSetpoint:
    u = np.asarray(u_ned, dtype=float)
    if not np.all(np.isfinite(u)):
        raise ValueError(f"thrust vector is not finite: {u!r}")
    tilt_clamped = False
    horizontal = math.hypot(u[0], u[1])
    vertical = max(u[2], 1e-6)   # a thrust vector pointing up (u_z <= 0) cannot be flown
    if u[2] <= 0.0 or horizontal > vertical * math.tan(max_tilt_rad):
        scale = vertical * math.tan(max_tilt_rad) / horizontal if horizontal > 0 else 0.0
        u = np.array([u[0] * scale, u[1] * scale, vertical])
        tilt_clamped = True
    thrust = float(np.linalg.norm(u))
    thrust_clamped = not thrust_min_n <= thrust <= thrust_max_n
    thrust_out = min(max(thrust, thrust_min_n), thrust_max_n)
    b3 = u / thrust
    # Body x perpendicular to the horizontal "right" vector of the heading, so
    # its horizontal projection points exactly along psi: Z-Y-X yaw = psi.
    right = np.array([-math.sin(yaw_rad), math.cos(yaw_rad), 0.0])
    b1 = np.cross(right, b3)
    b1 /= np.linalg.norm(b1)   # tilt <= max_tilt < 90 deg: never degenerate
    b2 = np.cross(b3, b1)
    rot = np.column_stack([b1, b2, b3])
    return AttitudeSetpoint(from_matrix(rot), thrust_out, tilt_clamped, thrust_clamped)
