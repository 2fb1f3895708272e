"""HMC5883L magnetometer on the APM 2.5, with the vehicle's own field (thesis 3.1.2, 3.2.2).

At each 50 Hz reading, in gauss, body frame:

    m      = R^T m_I + d_body + c I(w)            true field at the chip
    m~     = K_m m + b_m                          (3.1), Table 3.3 by default
    lsb    = round((m~ + noise) * 1090)           gain 1 (+-1.3 Ga)

* ``d_body`` is an external disturbance set with :meth:`Magnetometer.set_disturbance`.
  It is fixed to the body (a magnet or cable carried along, or a test's
  injected fault); an inertial disturbance is ``R^T d_I``, which the caller
  can pass each tick.
* ``I(w) = I_ref * mean_i (w_i / w_ref)^3``: motor current modelled as
  electrical power ~ propeller power ~ w^3 at constant battery voltage.
  ``c`` is the body-fixed field per amp of the power wiring.
* Everything the chip sees goes through ``K_m``, ``b_m``: the vehicle's soft
  and hard iron (and the sensor's gain errors) act on any field, whatever its
  source.
* Overflow: the ADC spans -2048..2047 counts; an axis beyond that reads
  ``MAG_OVERFLOW`` (-4096), per the datasheet's data-output register
  description.  At 1090 LSB/Ga that happens above 1.88 Ga; 1.3 Ga is the
  range the datasheet *recommends* for this gain, and readings between are
  returned linearly.
* Rate: ArduPilot drives the chip in single-measurement mode from its loop;
  the thesis runs it at 50 Hz (not a continuous-mode rate of the chip), so a
  reading is taken every 20 ms at the truth row that reaches the period.
"""
from __future__ import annotations

import math

import numpy as np

from firmware_sim.hal import MAG_LSB_PER_GAUSS, MAG_OVERFLOW, MAG_RANGE_LSB, MagSample
from firmware_sim.world.truth import TruthBlock
from flightmath._jit import njit
from flightmath.magnetometer_model import THUNDER_BAY_FIELD_NED_GAUSS, soft_iron_matrix
from flightmath.quaternion import matrix_elements

from .config import MagConfig
from .schedule import PeriodicSchedule

NOISE_BLOCK_ROWS = 1024

# Packed parameters: reference field, disturbance, K (row-major), b, field per amp, scalars.
_P_MI, _P_D, _P_K, _P_B, _P_C = 0, 3, 6, 15, 18
_P_IREF, _P_WREF, _P_SIGMA, _P_LEN = 21, 22, 23, 24


@njit(cache=True)
def _mag_kernel(q, rotor, par, noise):
    """One reading in counts, ``(x, y, z)``, from attitude ``q`` and rotor speeds."""
    # R^T m_I: row j of R^T is column j of R(q).
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = matrix_elements(q[0], q[1], q[2], q[3])
    mx, my, mz = par[_P_MI], par[_P_MI + 1], par[_P_MI + 2]
    ratio3 = 0.0
    for i in range(4):
        r = rotor[i] / par[_P_WREF]
        ratio3 += abs(r * r * r)
    current_a = par[_P_IREF] * 0.25 * ratio3
    m = np.empty(3)
    m[0] = r00 * mx + r10 * my + r20 * mz
    m[1] = r01 * mx + r11 * my + r21 * mz
    m[2] = r02 * mx + r12 * my + r22 * mz
    for j in range(3):
        m[j] += par[_P_D + j] + par[_P_C + j] * current_a
    out = np.empty(3, dtype=np.int64)
    for j in range(3):
        # (3.1): m~ = K m + b, then sensor noise, then the 1090 LSB/Ga gain.
        mt = (par[_P_K + 3 * j] * m[0] + par[_P_K + 3 * j + 1] * m[1]
              + par[_P_K + 3 * j + 2] * m[2] + par[_P_B + j] + par[_P_SIGMA] * noise[j])
        v = mt * MAG_LSB_PER_GAUSS
        # Valid iff it rounds into -2048..2047; NaN (v != v) is an overflow too.
        if v >= MAG_RANGE_LSB + 0.5 or v < -MAG_RANGE_LSB - 1.5 or v != v:
            out[j] = MAG_OVERFLOW
        else:
            out[j] = int(math.floor(v + 0.5))
    return out


class Magnetometer:
    """The HMC5883L: one :class:`MagSample` every 20 ms, ``None`` in between."""

    def __init__(self, params: MagConfig, rng: np.random.Generator,
                 field_ned_gauss=THUNDER_BAY_FIELD_NED_GAUSS):
        self.params = params
        self._rng = rng
        field = np.asarray(field_ned_gauss, dtype=float)
        if field.shape != (3,) or not np.all(np.isfinite(field)):
            raise ValueError(f"field_ned_gauss must be 3 finite numbers, got {field_ned_gauss!r}")
        self.soft_iron = soft_iron_matrix(params.scale_e, params.misalignment_rho_rad)
        self.hard_iron_gauss = np.asarray(params.offset_xi_gauss, dtype=float)
        par = np.zeros(_P_LEN)
        par[_P_MI:_P_MI + 3] = field
        par[_P_K:_P_K + 9] = self.soft_iron.ravel()
        par[_P_B:_P_B + 3] = self.hard_iron_gauss
        par[_P_C:_P_C + 3] = params.current_field_gauss_per_a
        par[_P_IREF] = params.current_at_ref_a
        par[_P_WREF] = params.current_ref_omega_rad_s
        par[_P_SIGMA] = params.noise_std_gauss
        self._par = par
        self._schedule = PeriodicSchedule(1.0 / params.rate_hz)
        self._noise = np.empty((0, 3))
        self._noise_pos = 0

    def set_disturbance(self, vec_gauss_body) -> None:
        """Add a body-fixed external field (gauss) to every reading until changed;
        pass zeros to remove it."""
        d = np.asarray(vec_gauss_body, dtype=float)
        if d.shape != (3,) or not np.all(np.isfinite(d)):
            raise ValueError("disturbance must be 3 finite numbers in gauss, "
                             f"got {vec_gauss_body!r}")
        self._par[_P_D:_P_D + 3] = d

    @property
    def disturbance_gauss_body(self) -> np.ndarray:
        return self._par[_P_D:_P_D + 3].copy()

    def sample(self, truth: TruthBlock) -> MagSample | None:
        row = self._schedule.due_row(truth.t_s)
        if row < 0:
            return None
        if self._noise_pos >= self._noise.shape[0]:
            self._noise = self._rng.standard_normal((NOISE_BLOCK_ROWS, 3))
            self._noise_pos = 0
        noise = self._noise[self._noise_pos]
        self._noise_pos += 1
        lsb = _mag_kernel(truth.q[row], truth.rotor_omega_rad_s[row], self._par, noise)
        x, y, z = lsb.tolist()
        return MagSample(int(round(float(truth.t_s[row]) * 1e6)), (x, y, z))
