"""A scripted hand that turns the vehicle about all axes (SITL stand-in for thesis 3.2.2).

For the magnetometer calibration someone holds the (disarmed) vehicle up and
turns it through every orientation.  :class:`HandTumble` does that in the
world: from ``start_s`` on it holds the vehicle ``height_m`` above the floor
and sets its attitude and body rate each tick, before the tick's physics.
The motion is chosen so the *field seen in the body*, ``R^T m_I``, sweeps the
whole sphere of directions: with ``R0`` turning ``m_I`` onto ``+z``,

    R(t)^T = Rz(phi(t)) Ry(theta(t)) R0,   phi = spin_rad_s t,
    theta  = a triangle wave 0 -> pi -> 0 with period 2 sweep_s,

so ``R^T m_I / |m_I|`` is a spiral from pole to pole and back, turn after
turn shifted.  With the defaults (10 s sweep, 4 rad/s spin) 1000 readings at
50 Hz fill ~99 % of the 100 equal cells the calibration's coverage counts;
the peak body rate is about 4.3 rad/s, a brisk hand.  Before ``start_s`` the
world is left alone (the firmware calibrates its gyro on the ground).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightmath.quaternion import conj, from_matrix, mul, to_rotvec

from .world.dynamics import P, Q, ROT, V, W


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _align_to_z(d) -> np.ndarray:
    """A rotation matrix taking unit vector ``d`` onto ``+z``."""
    d = np.asarray(d, float) / np.linalg.norm(d)
    axis = np.cross(d, [0.0, 0.0, 1.0])
    s, c = np.linalg.norm(axis), d[2]
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * kx @ kx


@dataclass(frozen=True)
class HandTumble:
    field_ned: tuple[float, float, float]
    start_s: float = 2.0
    sweep_s: float = 10.0
    spin_rad_s: float = 4.0
    height_m: float = 1.0

    def attitude(self, t_s: float) -> np.ndarray:
        """Quaternion (body -> NED) at time ``t_s`` (``t_s`` from the tumble's start)."""
        u = (t_s % (2 * self.sweep_s)) / self.sweep_s
        theta = math.pi * (u if u <= 1.0 else 2.0 - u)
        rt = _rz(self.spin_rad_s * t_s) @ _ry(theta) @ _align_to_z(self.field_ned)
        return from_matrix(rt.T)

    def body_rate(self, t_s: float, h: float = 1e-3) -> np.ndarray:
        """``Omega`` (body frame) from ``q^-1 dq/dt`` by a central difference."""
        q0, q1 = self.attitude(t_s - h), self.attitude(t_s + h)
        return to_rotvec(mul(conj(q0), q1)) / (2 * h)

    def apply(self, world) -> None:
        """Hold the vehicle and set its pose for the tick starting at ``world.t_s``."""
        t = world.t_s - self.start_s
        if t < 0:
            return
        x = world.x
        x[P] = (x[0], x[1], -self.height_m)
        x[V] = 0.0
        x[Q] = self.attitude(t)
        x[W] = self.body_rate(t)
        x[ROT] = 0.0
