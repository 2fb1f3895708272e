"""MPU6000 gyro and accelerometer as the APM 2.5 configures it (thesis 5.2).

Signal chain per axis, at the chip's internal 1 kHz rate (one truth row each):

    x = truth + bias + vibration + white noise        (SI: rad/s, m/s^2)
    y = DLPF(x)                                       2nd-order Butterworth
    every ``output_divider``-th y -> round(y * LSB/unit), clipped to int16

* Full scale: FS_SEL=2 (+-1000 deg/s, 32.8 LSB/(deg/s)) and AFS_SEL=1 (+-4 g,
  8192 LSB/g), constants in :mod:`firmware_sim.hal`.  A reading beyond range
  saturates at the int16 limits, as the chip's output register does.
* White noise from the datasheet noise density ``N`` (one-sided): a discrete
  white sequence at rate ``fs`` with std ``N sqrt(fs/2)`` has that density, so
  after the DLPF the rms is ``N sqrt(ENBW)``, ENBW ~ 1.11 f_c for this filter.
* Bias: drawn once at power-on, then a random walk ``b += s sqrt(dt) n``.
* DLPF: the register map gives only bandwidth and delay for DLPF_CFG=3
  (gyro 42 Hz / 4.8 ms, accel 44 Hz / 4.9 ms); a 2nd-order Butterworth at those
  cut-offs (bilinear, pre-warped) has a 5.4 ms DC group delay, the closest
  simple filter.  The true FIR/IIR inside the chip is not published.
* Rotor vibration (thesis 5.2.1), a phenomenological model: each rotor ``i``
  at speed ``w_i`` with shaft angle ``phi_i`` (integrated from ``w_i``) shakes
  the frame with amplitude ``k w_i^2`` (mass imbalance: centrifugal force
  ~ w^2) in the rotor plane at once-per-rev,
  ``a += k w^2 (cos phi, s_i sin phi, r_bp sin 2 phi)`` with the blade-pass
  (2x) term along body z, and rocks it about x, y:
  ``g += k_g w^2 (s_i sin phi, -cos phi, 0)`` (``s_i`` the rotor's spin sign).
  The mount (foam tape or gel) passes a fixed fraction of it.  It is added at
  1 kHz before the DLPF, so the filter attenuates (and the 1 kHz sampling
  aliases) it as on the real chip.

State (filter memory, shaft angles, bias, decimation counter) persists across
:meth:`Imu.sample` calls, so consecutive truth blocks form one continuous
signal.
"""
from __future__ import annotations

import math

import numpy as np

from firmware_sim.hal import (ACCEL_LSB_PER_M_S2, GYRO_LSB_PER_RAD_S, INT16_MAX,
                              INT16_MIN, ImuSample)
from firmware_sim.world.truth import TruthBlock
from flightmath._jit import njit
from flightmath.vehicle import ROTOR_SPIN

from .config import ImuConfig

TWO_PI = 2.0 * math.pi
NOISE_BLOCK_ROWS = 2048

# Layout of the packed state vector (one array keeps the jitted call cheap).
_ST_PHASE, _ST_BIAS, _ST_Z, _ST_LAST_T, _ST_COUNT, _ST_LEN = 0, 4, 10, 22, 23, 24
# Layout of the packed parameter vector.
_P_B0, _P_B1, _P_B2, _P_A1, _P_A2 = 0, 6, 12, 18, 24
_P_WHITE, _P_WALK, _P_KA, _P_KBP, _P_KG, _P_DIV, _P_LSB, _P_LEN = 30, 36, 42, 43, 44, 45, 46, 52


def butterworth2_lowpass(cutoff_hz: float, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Digital 2nd-order Butterworth low-pass ``(b, a)``, bilinear with pre-warping.

    ``H(s) = 1 / (s^2 + sqrt2 s + 1)`` at ``s = (1/K)(1 - z^-1)/(1 + z^-1)``,
    ``K = tan(pi f_c / f_s)``, so ``|H| = 1/sqrt2`` exactly at ``f_c``.
    """
    k = math.tan(math.pi * cutoff_hz / rate_hz)
    norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
    b0 = k * k * norm
    b = np.array([b0, 2.0 * b0, b0])
    a = np.array([1.0, 2.0 * (k * k - 1.0) * norm, (1.0 - math.sqrt(2.0) * k + k * k) * norm])
    return b, a


@njit(cache=True)
def _imu_kernel(t_s, omega, sf, rotor, noise, st, par, spin, out):
    """Run the chain over the rows of one block; fill ``out`` rows, return how many."""
    n_out = 0
    x = np.empty(6)
    for k in range(t_s.shape[0]):
        dt = t_s[k] - st[_ST_LAST_T]
        st[_ST_LAST_T] = t_s[k]
        ax = ay = az = gx = gy = 0.0
        for i in range(4):
            w = rotor[k, i]
            ph = st[_ST_PHASE + i] + w * dt
            ph -= TWO_PI * math.floor(ph / TWO_PI)  # keep the angle small: no precision loss
            st[_ST_PHASE + i] = ph
            amp_a = par[_P_KA] * w * w
            amp_g = par[_P_KG] * w * w
            c, s = math.cos(ph), math.sin(ph)
            ax += amp_a * c
            ay += amp_a * spin[i] * s
            az += par[_P_KBP] * amp_a * math.sin(2.0 * ph)
            gx += amp_g * spin[i] * s
            gy -= amp_g * c
        x[0] = omega[k, 0] + gx
        x[1] = omega[k, 1] + gy
        x[2] = omega[k, 2]
        x[3] = sf[k, 0] + ax
        x[4] = sf[k, 1] + ay
        x[5] = sf[k, 2] + az
        emit = st[_ST_COUNT] + 1.0 >= par[_P_DIV]
        st[_ST_COUNT] = 0.0 if emit else st[_ST_COUNT] + 1.0
        if emit:
            out[n_out, 0] = int(math.floor(t_s[k] * 1e6 + 0.5))
        for c in range(6):
            xc = x[c] + st[_ST_BIAS + c] + par[_P_WHITE + c] * noise[k, c]
            st[_ST_BIAS + c] += par[_P_WALK + c] * noise[k, 6 + c]
            # Direct form II transposed.
            z0 = st[_ST_Z + 2 * c]
            z1 = st[_ST_Z + 2 * c + 1]
            y = par[_P_B0 + c] * xc + z0
            st[_ST_Z + 2 * c] = par[_P_B1 + c] * xc - par[_P_A1 + c] * y + z1
            st[_ST_Z + 2 * c + 1] = par[_P_B2 + c] * xc - par[_P_A2 + c] * y
            if emit:
                v = y * par[_P_LSB + c]
                # Saturate before converting: the output register holds int16.
                v = min(max(v, INT16_MIN), INT16_MAX)
                out[n_out, 1 + c] = int(math.floor(v + 0.5))
        if emit:
            n_out += 1
    return n_out


class Imu:
    """The MPU6000 on the APM 2.5: 1 kHz truth rows in, 200 Hz int16 samples out."""

    def __init__(self, params: ImuConfig, rng: np.random.Generator):
        self.params = params
        self._rng = rng
        p = params
        fs = p.internal_rate_hz
        b_g, a_g = butterworth2_lowpass(p.dlpf_gyro_hz, fs)
        b_a, a_a = butterworth2_lowpass(p.dlpf_accel_hz, fs)
        par = np.empty(_P_LEN)
        for j, off in enumerate((_P_B0, _P_B1, _P_B2)):
            par[off:off + 3], par[off + 3:off + 6] = b_g[j], b_a[j]
        for j, off in ((1, _P_A1), (2, _P_A2)):
            par[off:off + 3], par[off + 3:off + 6] = a_g[j], a_a[j]
        # Discrete white noise of std N sqrt(fs/2) has one-sided density N.
        white_scale = math.sqrt(0.5 * fs)
        par[_P_WHITE:_P_WHITE + 3] = p.gyro_noise_density_rad_s_rthz * white_scale
        par[_P_WHITE + 3:_P_WHITE + 6] = p.accel_noise_density_m_s2_rthz * white_scale
        walk_scale = math.sqrt(1.0 / fs)
        par[_P_WALK:_P_WALK + 3] = p.gyro_bias_walk_rad_s_rts * walk_scale
        par[_P_WALK + 3:_P_WALK + 6] = p.accel_bias_walk_m_s2_rts * walk_scale
        mount = p.transmissibility
        par[_P_KA] = p.accel_vibration_m_s2_per_rad2_s2 * mount
        par[_P_KBP] = p.accel_blade_pass_ratio
        par[_P_KG] = p.gyro_vibration_rad_s_per_rad2_s2 * mount
        par[_P_DIV] = p.output_divider
        par[_P_LSB:_P_LSB + 3] = GYRO_LSB_PER_RAD_S
        par[_P_LSB + 3:_P_LSB + 6] = ACCEL_LSB_PER_M_S2
        self._par = par
        self._spin = ROTOR_SPIN.astype(float)

        st = np.zeros(_ST_LEN)
        st[_ST_PHASE:_ST_PHASE + 4] = rng.uniform(0.0, TWO_PI, 4)  # unrelated shaft angles
        st[_ST_BIAS:_ST_BIAS + 3] = p.gyro_bias_init_std_rad_s * rng.standard_normal(3)
        st[_ST_BIAS + 3:_ST_BIAS + 6] = p.accel_bias_init_std_m_s2 * rng.standard_normal(3)
        self._st = st
        self._started = False
        self._noise = np.empty((0, 12))
        self._noise_pos = 0
        self._out = np.empty((16, 7), dtype=np.int64)

    @property
    def gyro_bias_rad_s(self) -> np.ndarray:
        """The gyro's current bias (truth, for tests and logs; the firmware never sees it)."""
        return self._st[_ST_BIAS:_ST_BIAS + 3].copy()

    @property
    def accel_bias_m_s2(self) -> np.ndarray:
        return self._st[_ST_BIAS + 3:_ST_BIAS + 6].copy()

    def sample(self, truth: TruthBlock) -> list[ImuSample]:
        """The samples the chip outputs during this block (2 per 10 ms tick at 200 Hz)."""
        t_s = truth.t_s
        n = t_s.shape[0]
        if not self._started:
            self._start(truth)
        if n > self._out.shape[0]:
            self._out = np.empty((n, 7), dtype=np.int64)
        n_out = _imu_kernel(t_s, truth.omega_body_rad_s, truth.specific_force_body_m_s2,
                            truth.rotor_omega_rad_s, self._take_noise(n), self._st,
                            self._par, self._spin, self._out)
        return [ImuSample(r[0], (r[1], r[2], r[3]), (r[4], r[5], r[6]))
                for r in self._out[:n_out].tolist()]

    def _start(self, truth: TruthBlock) -> None:
        """Power-on: the filter sits in steady state at the first reading (no start-up
        transient, which the firmware would discard during its gyro calibration)."""
        st, par = self._st, self._par
        dt_nominal = 1.0 / self.params.internal_rate_hz
        if truth.t_s.shape[0] > 1:
            row_dt = float(truth.t_s[1] - truth.t_s[0])
            if abs(row_dt - dt_nominal) > 0.01 * dt_nominal:
                raise ValueError(f"IMU: truth rows are {row_dt:.6g} s apart but the chip model "
                                 f"runs at internal_rate_hz = {self.params.internal_rate_hz} Hz")
        st[_ST_LAST_T] = float(truth.t_s[0]) - 1.0 / self.params.internal_rate_hz
        x0 = np.concatenate([truth.omega_body_rad_s[0], truth.specific_force_body_m_s2[0]])
        x0 = x0 + st[_ST_BIAS:_ST_BIAS + 6]
        for c in range(6):
            # DF2T steady state for constant input x with unity DC gain (y = x).
            z1 = (par[_P_B2 + c] - par[_P_A2 + c]) * x0[c]
            st[_ST_Z + 2 * c + 1] = z1
            st[_ST_Z + 2 * c] = (par[_P_B1 + c] - par[_P_A1 + c]) * x0[c] + z1
        self._started = True

    def _take_noise(self, n: int) -> np.ndarray:
        """``n`` rows of standard normals from a pre-drawn block (one RNG call per ~200 ticks)."""
        if self._noise_pos + n > self._noise.shape[0]:
            self._noise = self._rng.standard_normal((max(NOISE_BLOCK_ROWS, n), 12))
            self._noise_pos = 0
        block = self._noise[self._noise_pos:self._noise_pos + n]
        self._noise_pos += n
        return block
