"""Synthetic IMU data from a known attitude trajectory (a test oracle).

The true attitude is integrated from a smooth body rate with scipy's
Rotation, independent of the code under test.  Measurements: gyro = rate +
bias + noise; accelerometer = -g R^T e3 + noise (hover, no linear
acceleration); magnetometer = R^T (m_I + disturbance) + noise.
"""
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

G = 9.81
M_I = np.array([0.15550, -0.01036, 0.54601])


@dataclass
class ImuRecord:
    t: np.ndarray
    truth: Rotation
    gyro: np.ndarray
    accel: np.ndarray
    mag: np.ndarray


def make_record(seconds=30.0, dt=0.01, seed=0, bias=(0.01, -0.015, 0.008), gyro_noise=0.005,
                accel_noise=0.3, mag_noise=0.003, disturbance=None, motion=0.3):
    """``disturbance(t) -> (3,)`` adds a field in NED gauss (None: none)."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds / dt))
    t = np.arange(n) * dt
    rate = motion * np.stack([np.sin(0.7 * t), np.cos(0.5 * t) * 0.8, 0.5 * np.sin(0.3 * t + 1)], 1)
    rots = [Rotation.identity()]
    for k in range(n - 1):
        rots.append(rots[-1] * Rotation.from_rotvec(rate[k] * dt))
    truth = Rotation.concatenate(rots)
    gyro = rate + np.asarray(bias) + gyro_noise * rng.standard_normal((n, 3))
    accel = truth.inv().apply(np.array([0.0, 0.0, -G])) + accel_noise * rng.standard_normal((n, 3))
    field = np.tile(M_I, (n, 1))
    if disturbance is not None:
        field = field + np.array([disturbance(tk) for tk in t])
    mag = truth.inv().apply(field) + mag_noise * rng.standard_normal((n, 3))
    return ImuRecord(t, truth, gyro, accel, mag)


def tilt_error_deg(q_est, truth_k: Rotation) -> float:
    """Angle between estimated and true vertical (roll/pitch error, heading excluded)."""
    est = Rotation.from_quat(q_est, scalar_first=True)
    up_est = est.inv().apply([0, 0, 1.0])
    up_true = truth_k.inv().apply([0, 0, 1.0])
    return float(np.degrees(np.arccos(np.clip(np.dot(up_est, up_true), -1, 1))))


def heading_error_deg(q_est, truth_k: Rotation) -> float:
    est = Rotation.from_quat(q_est, scalar_first=True)
    return float(np.degrees((truth_k.inv() * est).magnitude()))
