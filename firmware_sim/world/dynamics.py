"""Rigid-body quadrotor dynamics (thesis 2.20-2.27) with rotors and contact.

State vector ``x`` (17): position NED ``p``, velocity NED ``v``, attitude
``q`` (body FRD -> NED), body rate ``Omega``, rotor speeds ``w_1..4``.

    p' = v                                                        (2.20)
    m v' = m g e3 - T R e3 + F_drag + F_contact                   (2.21)
    q' = 1/2 q (x) (0, Omega)                                     (2.22, 2.28)
    I Omega' = tau - Omega x (I Omega + h) - h' + tau_contact     (2.23, 2.26)
    w_i' = (w_cmd,i - w_i) / tau_m                                (first-order ESC)
    T = b sum w_i^2 (2.25),   tau_3 = sum -s_i kappa w_i^2 (2.27)

``h = I_r sum s_i w_i e3`` is the rotors' angular momentum in the body frame
(``s_i`` the spin sign of :data:`flightmath.vehicle.ROTOR_SPIN`); ``Omega x h``
is the gyroscopic torque G_a of (2.26) and ``-h'`` the reaction to a rotor
spinning up, which (2.24) expresses as ``I_r w' = tau_i - Q_i``.  The thesis's
printed (2.23) lost the inertia matrix; this is the Euler equation it stands for.

Contact: each of four landing-gear feet is a spring-damper against the surface
below it (the platform top when the foot is over the platform, else the
floor), pushing only (``F_n >= 0``), with regularised Coulomb friction.  The
clamp and the damper can only remove energy (see tests/world/test_contact.py).

The integrator is classical RK4 at the physics step (1 kHz by default) over
one firmware tick, all inside one numba kernel.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightmath._jit import njit
from flightmath.params import spec
from flightmath.vehicle import GRAVITY_M_S2, Vehicle

N_STATE = 17
P, V, Q, W, ROT = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13), slice(13, 17)

# Layout of the parameter vector handed to the kernel.
(_M, _G, _IXX, _IYY, _IZZ, _D, _B, _KAPPA, _IR, _TAUM, _K, _C, _MU, _VEPS,
 _GH, _GW, _DRAG, _NPAR) = range(18)

# Platform row layout (one row per RK stage time).
PLAT_Z, PLAT_VZ, PLAT_X, PLAT_Y, PLAT_VX, PLAT_VY, PLAT_HALF = range(7)
N_PLAT = 7


@dataclass(frozen=True)
class ContactParams:
    stiffness_n_m: float = spec(3000.0, gt=0.0, le=1e6, unit="N/m", doc="per foot")
    damping_n_s_m: float = spec(30.0, ge=0.0, le=1e4, unit="N s/m", doc="per foot")
    friction_coeff: float = spec(0.6, ge=0.0, le=2.0, doc="Coulomb mu, rubber feet on wood")
    friction_v_eps_m_s: float = spec(0.02, gt=0.0, le=1.0, unit="m/s",
                                     doc="below this slip speed friction is viscous")


@dataclass(frozen=True)
class PhysicsParams:
    step_s: float = spec(0.001, gt=0.0, le=0.001, unit="s", doc=">= 1 kHz")
    linear_drag_n_s_m: float = spec(0.15, ge=0.0, le=10.0, unit="N s/m",
                                    doc="rotor-induced drag, horizontal and vertical; assumed")
    contact: ContactParams = ContactParams()


def param_vector(vehicle: Vehicle, physics: PhysicsParams) -> np.ndarray:
    a, r, c = vehicle.airframe, vehicle.rotors, physics.contact
    out = np.zeros(_NPAR)
    out[_M], out[_G] = a.mass_kg, GRAVITY_M_S2
    out[_IXX], out[_IYY], out[_IZZ] = a.inertia_kg_m2
    out[_D], out[_B], out[_KAPPA] = a.arm_length_m, r.thrust_coeff, r.torque_coeff
    out[_IR], out[_TAUM] = r.rotor_inertia_kg_m2, r.time_constant_s
    out[_K], out[_C], out[_MU], out[_VEPS] = (c.stiffness_n_m, c.damping_n_s_m,
                                             c.friction_coeff, c.friction_v_eps_m_s)
    out[_GH], out[_GW] = a.gear_height_m, a.gear_half_width_m
    out[_DRAG] = physics.linear_drag_n_s_m
    return out


def initial_state(position_ned_m=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0),
                  velocity_ned_m_s=(0.0, 0.0, 0.0), omega_body_rad_s=(0.0, 0.0, 0.0),
                  rotor_omega_rad_s=(0.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    x = np.zeros(N_STATE)
    x[P], x[V], x[Q] = position_ned_m, velocity_ned_m_s, q
    x[Q] /= np.linalg.norm(x[Q])
    x[W], x[ROT] = omega_body_rad_s, rotor_omega_rad_s
    return x


@njit(cache=True)
def _rot(q):
    w, x, y, z = q[0], q[1], q[2], q[3]
    r = np.empty((3, 3))
    r[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    r[0, 1] = 2.0 * (x * y - w * z)
    r[0, 2] = 2.0 * (x * z + w * y)
    r[1, 0] = 2.0 * (x * y + w * z)
    r[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    r[1, 2] = 2.0 * (y * z - w * x)
    r[2, 0] = 2.0 * (x * z - w * y)
    r[2, 1] = 2.0 * (y * z + w * x)
    r[2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return r


@njit(cache=True)
def _cross(a, b):
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@njit(cache=True)
def contact_wrench(x, prm, plat):
    """Total contact force (NED) and torque (body) from the four feet."""
    r = _rot(x[6:10])
    force = np.zeros(3)
    torque_b = np.zeros(3)
    w, gh = prm[_GW], prm[_GH]
    omega = x[10:13]
    for i in range(4):
        foot_b = np.empty(3)
        foot_b[0] = w if i < 2 else -w
        foot_b[1] = w if (i % 2) == 0 else -w
        foot_b[2] = gh
        foot = x[0:3] + r @ foot_b
        over = (abs(foot[0] - plat[PLAT_X]) <= plat[PLAT_HALF]
                and abs(foot[1] - plat[PLAT_Y]) <= plat[PLAT_HALF])
        if over:
            zs, vsx, vsy, vsz = plat[PLAT_Z], plat[PLAT_VX], plat[PLAT_VY], plat[PLAT_VZ]
        else:
            zs, vsx, vsy, vsz = 0.0, 0.0, 0.0, 0.0
        depth = foot[2] - zs  # > 0: the foot is below the surface (NED z down)
        if depth <= 0.0:
            continue
        vfoot = x[3:6] + r @ _cross(omega, foot_b)
        vrx, vry, vrz = vfoot[0] - vsx, vfoot[1] - vsy, vfoot[2] - vsz
        fn = prm[_K] * depth + prm[_C] * vrz
        if fn <= 0.0:
            continue  # the surface never pulls
        slip = math.sqrt(vrx * vrx + vry * vry + prm[_VEPS] * prm[_VEPS])
        f = np.empty(3)
        f[0] = -prm[_MU] * fn * vrx / slip
        f[1] = -prm[_MU] * fn * vry / slip
        f[2] = -fn
        force += f
        torque_b += _cross(foot_b, r.T @ f)
    return force, torque_b


@njit(cache=True)
def derivative(x, w_cmd, prm, plat):
    """``dx/dt`` of the state for rotor commands ``w_cmd`` and platform row ``plat``."""
    dx = np.empty(N_STATE)
    q = x[6:10]
    omega = x[10:13]
    rot = x[13:17]
    r = _rot(q)
    w2 = rot * rot
    thrust = prm[_B] * (w2[0] + w2[1] + w2[2] + w2[3])  # (2.25)
    fc, tc = contact_wrench(x, prm, plat)
    dx[0:3] = x[3:6]  # (2.20)
    for k in range(3):  # (2.21), thrust along -body z
        dx[3 + k] = (-thrust * r[k, 2] - prm[_DRAG] * x[3 + k] + fc[k]) / prm[_M]
    dx[5] += prm[_G]
    # (2.28): q' = 1/2 q (x) (0, Omega)
    w, a, b, c = q[0], q[1], q[2], q[3]
    dx[6] = 0.5 * (-a * omega[0] - b * omega[1] - c * omega[2])
    dx[7] = 0.5 * (w * omega[0] + b * omega[2] - c * omega[1])
    dx[8] = 0.5 * (w * omega[1] - a * omega[2] + c * omega[0])
    dx[9] = 0.5 * (w * omega[2] + a * omega[1] - b * omega[0])
    # Rotors: first-order response to the ESC command.
    for i in range(4):
        dx[13 + i] = (w_cmd[i] - rot[i]) / prm[_TAUM]
    db = prm[_D] * prm[_B]
    tau = np.empty(3)
    tau[0] = db * (w2[1] - w2[3])  # (4.12)
    tau[1] = db * (w2[0] - w2[2])
    tau[2] = prm[_KAPPA] * (w2[0] - w2[1] + w2[2] - w2[3])
    # Rotor angular momentum along body z and its rate (spin signs -,+,-,+).
    hz = prm[_IR] * (-rot[0] + rot[1] - rot[2] + rot[3])
    hz_dot = prm[_IR] * (-dx[13] + dx[14] - dx[15] + dx[16])
    ixx, iyy, izz = prm[_IXX], prm[_IYY], prm[_IZZ]
    lx, ly, lz = ixx * omega[0], iyy * omega[1], izz * omega[2] + hz
    gyro_x = omega[1] * lz - omega[2] * ly  # Omega x (I Omega + h)
    gyro_y = omega[2] * lx - omega[0] * lz
    gyro_z = omega[0] * ly - omega[1] * lx
    dx[10] = (tau[0] + tc[0] - gyro_x) / ixx
    dx[11] = (tau[1] + tc[1] - gyro_y) / iyy
    dx[12] = (tau[2] + tc[2] - gyro_z - hz_dot) / izz
    return dx


@njit(cache=True)
def _renorm(x):
    n = math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
    x[6:10] /= n


@njit(cache=True)
def simulate_tick(x, w_cmd, prm, plat_rows, n_steps, h, out_states, out_accel):
    """Advance ``x`` by ``n_steps`` RK4 steps of ``h``; returns the new state.

    ``plat_rows`` holds the platform at times ``t0 + j h/2``, ``j = 0..2n``
    (the RK4 stage times).  After step ``k`` the state goes to
    ``out_states[k]`` and the NED acceleration at that state to
    ``out_accel[k]`` (for the accelerometer's specific force).
    """
    x = x.copy()
    for k in range(n_steps):
        p0 = plat_rows[2 * k]
        pm = plat_rows[2 * k + 1]
        p1 = plat_rows[2 * k + 2]
        k1 = derivative(x, w_cmd, prm, p0)
        k2 = derivative(x + 0.5 * h * k1, w_cmd, prm, pm)
        k3 = derivative(x + 0.5 * h * k2, w_cmd, prm, pm)
        k4 = derivative(x + h * k3, w_cmd, prm, p1)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        _renorm(x)
        out_states[k] = x
        out_accel[k] = derivative(x, w_cmd, prm, p1)[3:6]
    return x

