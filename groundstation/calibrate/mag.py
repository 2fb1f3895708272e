"""Magnetometer calibration, the pure part (thesis 3.2.2): samples in, parameters out.

The model is (3.1), ``m~ = K_m(E, rho) m + xi`` with the lower-triangular
``K_m`` of :func:`flightmath.magnetometer_model.soft_iron_matrix``; the
firmware applies (3.2), ``m = K_m^-1 (m~ - xi)``.  Because the Earth's field has
one magnitude ``|m_I|`` wherever the vehicle points, the readings lie on the
ellipsoid ``|K_m^-1 (m~ - xi)| = |m_I|`` (3.3), which fixes all nine numbers:
``K_m K_m^T`` is the ellipsoid's shape (6), ``xi`` its centre (3), and a
lower-triangular ``K_m`` with a positive diagonal is the Cholesky factor of
``K_m K_m^T``, so it is unique.

How the fit runs, and why:

1. **Coverage first.**  A fit to readings from a few directions extrapolates
   the ellipsoid from one patch and can be badly wrong while its residuals look
   perfect.  The sphere of directions is cut into :data:`COVERAGE_BINS` equal
   Fibonacci cells (each about 0.126 sr, ~23 deg across); a cell counts when
   :data:`MIN_PER_BIN` readings point into it, directions taken from the centre
   of a linear sphere fit.  Below ``min_coverage`` (default
   :data:`MIN_COVERAGE`, half the sphere) the fit is refused and the message
   says how much was covered.
2. **Start from the thesis's algebraic fit.**  (3.4)-(3.5): least squares
   for the nine ratios ``C_l / C_10`` of the quadric through the readings, then
   its centre and shape, whose Cholesky factor is the starting ``K_m``.  It is
   linear, so it needs no initial guess (the thesis started its nonlinear
   solve at ``E = 1, rho = 0, xi = 0``; for readings scaled by 0.7 and offset by
   0.1 G that start is far away).
3. **Refine** with :func:`scipy.optimize.least_squares` on the residual
   ``|K_m^-1 (m~_i - xi)| - |m_I|`` in gauss, which weighs every reading by the
   same sensor noise (the algebraic residual does not).
4. **Refuse a degenerate fit.**  The parameter covariance
   ``s^2 (J^T J)^-1`` at the solution gives each parameter's standard error; a
   singular ``J`` or a standard error above :data:`MAX_STD` means the readings
   do not pin the parameter down.  A solution outside what a calibration may
   hold (:data:`flightmath.magnetometer_model.CALIBRATION_LIMITS`, the firmware's
   bounds) is refused too.

``hard_iron=True`` is the thesis's special case ``K_m = I``: only ``xi`` is
written.  Its fit is a sphere with a free radius (the readings' radius is
``E |m_I|``, not ``|m_I|``, and forcing ``|m_I|`` makes the centre nearly
unobservable when ``E`` is far from 1); the radius is reported so the user sees
how far the magnitude is off.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from flightmath.magnetometer_model import (CALIBRATION_LIMITS, calibration_limit_problem, correct,
                                          soft_iron_matrix)

MIN_SAMPLES = 1000          # thesis 3.2.2: "at least 1000 samples"
COVERAGE_BINS = 100         # equal-area cells on the sphere of directions
MIN_PER_BIN = 2             # readings a cell needs to count as covered
MIN_COVERAGE = 0.5          # fraction of cells (half the sphere of directions)
MAX_STD = {"scale": 0.01, "misalignment_rad": 0.01, "offset_gauss": 0.005}
MAX_CONDITION = 1e8         # of the Jacobian at the solution
MAX_EVALUATIONS = 100       # a well-posed fit from the algebraic start takes < 10


class CalibrationError(ValueError):
    """The samples cannot give a trustworthy calibration; the message says why."""


@dataclass(frozen=True)
class MagCalibration:
    """The nine parameters of (3.1), named as firmware.toml's [mag_calibration]."""
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    misalignment_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset_gauss: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def k(self) -> np.ndarray:
        return soft_iron_matrix(self.scale, self.misalignment_rad)

    @property
    def b(self) -> np.ndarray:
        return np.asarray(self.offset_gauss, dtype=float)

    def correct(self, m_tilde) -> np.ndarray:
        """(3.2) for readings ``(N, 3)``."""
        return correct(m_tilde, self.k, self.b)

    def distort(self, m) -> np.ndarray:
        """(3.1): what the chip reads for true field(s) ``m``."""
        return np.asarray(m, dtype=float) @ self.k.T + self.b

    def as_table(self) -> dict:
        return {"scale": list(self.scale), "misalignment_rad": list(self.misalignment_rad),
                "offset_gauss": list(self.offset_gauss)}


@dataclass(frozen=True)
class FitResult:
    calibration: MagCalibration
    std: MagCalibration              # standard error of each parameter (hard iron: scale/rho 0)
    hard_iron: bool
    n_samples: int
    coverage: float                  # fraction of COVERAGE_BINS cells covered
    field_gauss: float               # |m_I| the fit aimed for
    sphere_radius_gauss: float       # radius of the readings' best sphere
    magnitude_std_before: float      # spread of |m~| (raw readings)
    magnitude_std_after: float       # spread of |K^-1 (m~ - xi)|
    rms_residual_gauss: float
    condition: float


def fibonacci_directions(n: int = COVERAGE_BINS) -> np.ndarray:
    """``n`` near-uniform unit vectors (Fibonacci lattice): cell centres of equal area."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = math.pi * (1.0 + math.sqrt(5.0)) * i
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


_CELLS = fibonacci_directions()


def coverage(directions, min_per_bin: int = MIN_PER_BIN) -> float:
    """Fraction of the :data:`COVERAGE_BINS` cells holding ``min_per_bin`` directions."""
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    if d.shape[0] == 0:
        return 0.0
    norms = np.linalg.norm(d, axis=1, keepdims=True)
    d = d / np.where(norms > 0, norms, 1.0)
    counts = np.bincount(np.argmax(d @ _CELLS.T, axis=1), minlength=len(_CELLS))
    return float(np.mean(counts >= min_per_bin))


def sphere_fit(m) -> tuple[np.ndarray, float]:
    """Linear least-squares sphere ``|m - c|^2 = r^2``: ``(c, r)``.

    ``|m|^2 = 2 c.m + (r^2 - |c|^2)`` is linear in ``c`` and the constant.
    """
    m = np.asarray(m, dtype=float)
    a = np.column_stack([2.0 * m, np.ones(len(m))])
    sol, *_ = np.linalg.lstsq(a, np.sum(m * m, axis=1), rcond=None)
    c = sol[:3]
    r2 = sol[3] + c @ c
    return c, math.sqrt(r2) if r2 > 0 else 0.0


def sample_coverage(m) -> float:
    """Coverage of raw readings, directions taken from their sphere-fit centre
    (what the collector shows live and what :func:`fit` checks)."""
    m = np.asarray(m, dtype=float)
    if len(m) < 10:
        return 0.0
    c, _ = sphere_fit(m)
    return coverage(m - c)


def params_from_matrix(k) -> MagCalibration:
    """``E, rho`` of a lower-triangular ``K_m`` with a positive diagonal (inverse of (3.1)'s form)."""
    k = np.asarray(k, dtype=float)
    e1 = k[0, 0]
    e2 = math.hypot(k[1, 0], k[1, 1])
    e3 = float(np.linalg.norm(k[2]))
    r1 = math.atan2(k[1, 0], k[1, 1])
    r3 = math.asin(max(-1.0, min(1.0, k[2, 1] / e3)))
    r2 = math.atan2(k[2, 0], k[2, 2])
    return MagCalibration((e1, e2, e3), (r1, r2, r3), (0.0, 0.0, 0.0))


def algebraic_fit(m, field_gauss: float) -> MagCalibration | None:
    """(3.4)-(3.5): the quadric through the readings, as ``E, rho, xi``; None if not an ellipsoid."""
    m = np.asarray(m, dtype=float)
    x, y, z = m.T
    d = np.column_stack([x * x, x * y, x * z, y * y, y * z, z * z, x, y, z])   # (3.5)
    c, *_ = np.linalg.lstsq(d, np.ones(len(m)), rcond=None)                   # C_l / C_10
    a = np.array([[c[0], c[1] / 2, c[2] / 2], [c[1] / 2, c[3], c[4] / 2], [c[2] / 2, c[4] / 2, c[5]]])
    g = c[6:9]
    try:
        centre = -0.5 * np.linalg.solve(a, g)
        s = 1.0 + centre @ a @ centre          # (m - xi)^T A (m - xi) = s
        kkt = s * np.linalg.inv(a) / field_gauss ** 2
        k = np.linalg.cholesky(kkt)             # fails unless an ellipsoid (A/s positive definite)
    except np.linalg.LinAlgError:
        return None
    shape = params_from_matrix(k)
    return MagCalibration(shape.scale, shape.misalignment_rad, tuple(float(v) for v in centre))


def _pack(cal: MagCalibration) -> np.ndarray:
    return np.array([*cal.scale, *cal.misalignment_rad, *cal.offset_gauss], dtype=float)


def _unpack(p) -> MagCalibration:
    p = [float(v) for v in p]
    return MagCalibration(tuple(p[0:3]), tuple(p[3:6]), tuple(p[6:9]))


def _full_residual(p, m, field):
    k = soft_iron_matrix(p[0:3], p[3:6])
    corrected = np.linalg.solve(k, (m - p[6:9]).T).T            # (3.2)
    return np.linalg.norm(corrected, axis=1) - field             # (3.3)


def _sphere_residual(p, m):
    return np.linalg.norm(m - p[0:3], axis=1) - p[3]


def _std(res, n_params: int) -> tuple[np.ndarray, float]:
    """Standard errors from ``s^2 (J^T J)^-1`` and the Jacobian's condition number."""
    j = res.jac
    sv = np.linalg.svd(j, compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    dof = max(1, len(res.fun) - n_params)
    s2 = float(res.fun @ res.fun) / dof
    if not math.isfinite(cond) or cond > MAX_CONDITION:
        return np.full(n_params, math.inf), cond
    cov = np.linalg.inv(j.T @ j) * s2
    return np.sqrt(np.clip(np.diag(cov), 0.0, None)), cond


def check_samples(m, *, min_samples: int = MIN_SAMPLES) -> np.ndarray:
    m = np.asarray(m, dtype=float)
    if m.ndim != 2 or m.shape[1] != 3:
        raise CalibrationError(f"expected readings as N x 3 (mx, my, mz), got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(m), axis=1))[0])
        raise CalibrationError(f"reading {bad + 1} is not finite: {m[bad].tolist()}")
    if len(m) < min_samples:
        raise CalibrationError(f"too few samples: {len(m)}, need at least {min_samples} "
                               "(thesis 3.2.2); keep turning the vehicle about all axes")
    return m


def fit(m_tilde, field_gauss: float, *, hard_iron: bool = False,
        min_samples: int = MIN_SAMPLES, min_coverage: float = MIN_COVERAGE) -> FitResult:
    """Fit (3.1) to raw readings ``(N, 3)`` in gauss; ``field_gauss`` is ``|m_I|``.

    Raises :class:`CalibrationError` for too few samples, too little coverage
    or a degenerate fit; nothing is returned then, so nothing can be written.
    """
    m = check_samples(m_tilde, min_samples=min_samples)
    if not (math.isfinite(field_gauss) and field_gauss > 0):
        raise CalibrationError(f"|m_I| must be a positive number of gauss, got {field_gauss!r}")
    cov = sample_coverage(m)
    if cov < min_coverage:
        raise CalibrationError(
            f"too little coverage: the readings point into {cov:.0%} of the sphere of directions, "
            f"need {min_coverage:.0%} ({COVERAGE_BINS} cells, {MIN_PER_BIN} readings each); "
            "turn the vehicle about all three axes, upside down too")
    centre, radius = sphere_fit(m)
    if hard_iron:
        res = least_squares(_sphere_residual, np.array([*centre, radius]), args=(m,),
                            x_scale=np.full(4, 0.01), max_nfev=MAX_EVALUATIONS)
        std, cond = _std(res, 4)
        cal = MagCalibration(offset_gauss=tuple(float(v) for v in res.x[:3]))
        stderr = MagCalibration((0.0,) * 3, (0.0,) * 3, tuple(float(v) for v in std[:3]))
        radius = float(res.x[3])
    else:
        start = algebraic_fit(m, field_gauss)
        if start is None or not all(abs(r) < 1.2 for r in start.misalignment_rad):
            start = MagCalibration((radius / field_gauss,) * 3, (0.0,) * 3,
                                   tuple(float(v) for v in centre))
        lo = np.array([0.01] * 3 + [-1.5] * 3 + [-10.0] * 3)
        hi = np.array([100.0] * 3 + [1.5] * 3 + [10.0] * 3)
        res = least_squares(_full_residual, np.clip(_pack(start), lo + 1e-9, hi - 1e-9),
                            args=(m, field_gauss), bounds=(lo, hi), x_scale=np.full(9, 0.01),
                            max_nfev=MAX_EVALUATIONS)
        std, cond = _std(res, 9)
        cal, stderr = _unpack(res.x), _unpack(std)
    _check_determined(stderr, cond, hard_iron)
    if res.status <= 0:
        raise CalibrationError(f"degenerate fit: the solver did not converge ({res.message})")
    _check_bounds(cal)
    corrected = cal.correct(m)
    mag_after = np.linalg.norm(corrected, axis=1)
    return FitResult(cal, stderr, hard_iron, len(m), cov, float(field_gauss), radius,
                     float(np.std(np.linalg.norm(m, axis=1))), float(np.std(mag_after)),
                     float(np.sqrt(np.mean(res.fun ** 2))), cond)


def _check_determined(stderr: MagCalibration, cond: float, hard_iron: bool) -> None:
    if not math.isfinite(cond) or cond > MAX_CONDITION:
        raise CalibrationError(f"degenerate fit: the readings do not determine the "
                               f"{'offsets' if hard_iron else 'nine parameters'} (Jacobian condition "
                               f"number {cond:.3g} > {MAX_CONDITION:.0g}); turn the vehicle about "
                               "all three axes")
    for name, limit in MAX_STD.items():
        values = getattr(stderr, name)
        worst = max(values)
        if worst > limit:
            raise CalibrationError(f"degenerate fit: {name} is uncertain by {worst:.3g} "
                                   f"(> {limit:g}); collect readings over more of the sphere")


def _check_bounds(cal: MagCalibration) -> None:
    for name in CALIBRATION_LIMITS:
        for i, v in enumerate(getattr(cal, name)):
            if (problem := calibration_limit_problem(name, v)) is not None:
                raise CalibrationError(f"degenerate fit: {name}[{i}] = {v:.4g} is {problem}, "
                                       "what the firmware accepts")


def describe(result: FitResult) -> str:
    """The parameters as the thesis tabulates them (Tables 3.2, 3.3), with standard errors."""
    c, s = result.calibration, result.std
    lines = [f"{'hard-iron (K_m = I)' if result.hard_iron else 'full (3.1)'} fit of "
             f"{result.n_samples} samples, coverage {result.coverage:.0%}, |m_I| = "
             f"{result.field_gauss:.5f} G",
             "    E                   rho (rad)           xi (G)"]
    for i in range(3):
        lines.append(f"{i + 1}   {c.scale[i]:.4f} +- {s.scale[i]:.4f}   "
                     f"{c.misalignment_rad[i]:+.4f} +- {s.misalignment_rad[i]:.4f}   "
                     f"{c.offset_gauss[i]:+.4f} +- {s.offset_gauss[i]:.4f}")
    lines.append(f"|m| spread: {result.magnitude_std_before * 1000:.1f} mG before, "
                 f"{result.magnitude_std_after * 1000:.1f} mG after; rms residual "
                 f"{result.rms_residual_gauss * 1000:.2f} mG")
    if result.hard_iron:
        lines.append(f"readings' sphere radius {result.sphere_radius_gauss:.4f} G = "
                     f"{result.sphere_radius_gauss / result.field_gauss:.3f} |m_I| "
                     "(hard iron leaves this scale in the corrected field)")
    return "\n".join(lines)
