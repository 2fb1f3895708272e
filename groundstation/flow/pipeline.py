"""One frame in, one inertial average optical flow out: ``frame -> w`` (thesis 2.3.4, Fig. 2.6).

    preprocess (gray, blur, equalise; brightness and texture)        preprocess.py
 -> track the 208-point grid prev -> cur, forward-backward checked   tracking.py
 -> rays on the unit sphere (undistort, mount into body axes)        sphere.py
 -> derotate with the attitude increment q(t0)^-1 (x) q(t1)          sphere.py
 -> w = (v - v_t)/d in NED by robust least squares (or the cap)      inertial_average.py
 -> FlowEstimate at the midpoint of the two capture times, with quality and a validity flag.

Attitudes are plain inputs (``q_body_to_ned`` at each frame's capture time), so the pipeline
runs from telemetry (``AttitudeBuffer.attitude_at``) or from attitude given directly.  A frame
that cannot give a trustworthy number (too dark, textureless, unrelated to the previous one, no
attitude, cap outside the field of view) gives ``valid=False`` with a reason and ``w_ned=None``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flightmath import quaternion as quat
from flightmath.camera import CameraParams
from flightmath.quaternion import unit_or_none
from flightmath.params import spec

from .inertial_average import cap_estimate, lsq_estimate
from .preprocess import EQUALISATIONS, Prepared, Preprocessor
from .sphere import SphereCamera, spherical_flow
from .features import CellCorners
from .tracking import LucasKanade, grid_cell_area_px2, make_grid

ESTIMATORS = ("lsq", "cap")
FEATURES = ("cells", "grid")


@dataclass(frozen=True)
class FlowParams:
    n_points: int = spec(208, ge=8, le=5000, doc="grid points tracked (thesis 2.3.4)")
    features: str = spec("cells", choices=FEATURES,
                         doc='"cells": each grid cell\'s strongest corner, found in every frame '
                             '(features.py; least squares only: the cap integral is a '
                             'quadrature on the fixed grid); "grid": the thesis\'s grid points')
    corner_block_px: int = spec(5, ge=3, le=15, unit="px",
                                doc="structure-tensor block at half resolution")
    corner_min_relative: float = spec(0.05, ge=0.0, le=1.0,
                                      doc="a cell is kept if its best corner scores this "
                                          "fraction of the 90th percentile of the cells' scores")
    lk_window_px: int = spec(15, ge=5, le=61, unit="px")
    pyramid_levels: int = spec(3, ge=0, le=6)
    lk_max_iterations: int = spec(20, ge=1, le=100)
    lk_epsilon_px: float = spec(0.03, gt=0.0, le=1.0, unit="px")
    lk_min_eigenvalue: float = spec(1e-3, ge=0.0, le=1.0, doc="LK's minEigThreshold")
    fb_threshold_px: float = spec(0.5, gt=0.0, le=10.0, unit="px",
                                  doc="forward-backward round-trip error allowed")
    predict_rotation: bool = spec(True, doc="seed LK with the grid moved by the attitude increment")
    equalisation: str = spec("hist", choices=EQUALISATIONS)
    blur_ksize: int = spec(3, ge=0, le=15, unit="px", doc="Gaussian blur kernel, odd (0: none)")
    estimator: str = spec("lsq", choices=ESTIMATORS)
    robust_scale_px: float = spec(0.3, gt=0.0, le=20.0, unit="px",
                                  doc="Huber knee, as an image displacement over one frame")
    inlier_threshold_px: float = spec(1.0, gt=0.0, le=50.0, unit="px")
    irls_iterations: int = spec(8, ge=1, le=50)
    min_inliers: int = spec(30, ge=3, le=5000)
    min_inlier_fraction: float = spec(0.25, ge=0.0, le=1.0,
                                      doc="low enough for a deck edge in view: the plane below wins")
    max_residual_px: float = spec(0.5, gt=0.0, le=50.0, unit="px",
                                  doc="the cap's bound on its points' RMS residual")
    lsq_max_residual_px: float = spec(0.9, gt=0.0, le=50.0, unit="px",
                                      doc="least squares: the inliers' RMS residual, a gross "
                                          "check; the standard errors below are the measure "
                                          "of trust (sensor noise raises the residual of every "
                                          "point but averages out of w)")
    max_w_std_xy_1_s: float = spec(0.01, gt=0.0, le=10.0, unit="1/s",
                                   doc="largest standard error of w_x, w_y (least squares)")
    max_w_std_z_1_s: float = spec(0.02, gt=0.0, le=10.0, unit="1/s",
                                  doc="largest standard error of w_z (least squares)")
    min_texture: float = spec(2.5, ge=0.0, le=255.0,
                              doc="preprocess.texture_strength; sensor noise of 8 grey "
                                  "levels alone scores 2.3")
    min_brightness: float = spec(8.0, ge=0.0, le=255.0, doc="grey levels")
    max_brightness: float = spec(248.0, ge=0.0, le=255.0, doc="grey levels")
    max_dt_s: float = spec(0.2, gt=0.0, le=10.0, unit="s")
    cap_min_theta0_deg: float = spec(6.0, gt=0.0, le=90.0, unit="deg")
    cap_max_theta0_deg: float = spec(30.0, gt=0.0, le=90.0, unit="deg")
    plane_normal_ned: tuple[float, ...] = spec((0.0, 0.0, 1.0), length=3, ge=-1.0, le=1.0,
                                               doc="unit normal of the platform, toward it")


@dataclass(frozen=True)
class FlowEstimate:
    """``w_ned = (v - v_t)/d`` (1/s) at ``t_s``, the midpoint of the two capture times.

    ``w_ned`` is None unless ``valid``; ``reason`` says why not (empty when valid).
    ``n_tracked`` points passed tracking and the forward-backward check, ``n_inliers`` of them
    the estimator kept; ``residual_rms_px`` is their model residual as an image displacement
    over the frame interval; ``texture`` the weaker of the two frames' texture strengths;
    ``condition`` the condition number of the 3x3 system (the z axis is the weak one);
    ``theta0_rad`` the cap's half-angle (the cap estimator only, else NaN).
    ``points_px``/``next_points_px`` are the ``n_tracked`` grid points in the earlier and the
    later frame (for display, e.g. telemetry flow vectors); None before tracking ran."""
    t_s: float
    w_ned: np.ndarray | None
    valid: bool
    reason: str
    n_tracked: int
    n_inliers: int
    residual_rms_px: float
    texture: float
    dt_s: float
    estimator: str
    condition: float = float("nan")
    theta0_rad: float = float("nan")
    w_std: tuple = (float("nan"),) * 3         # standard error of w_ned per axis (lsq), 1/s
    points_px: np.ndarray | None = None        # (N, 2) tracked points in the earlier frame
    next_points_px: np.ndarray | None = None   # (N, 2) the same points in the later frame


class FlowPipeline:
    """Stateful shell: keeps the previous preprocessed frame, so each frame is prepared once."""

    def __init__(self, camera_params: CameraParams = CameraParams(),
                 params: FlowParams = FlowParams()):
        self.camera, self.params = camera_params, params
        margin = params.lk_window_px / 2.0 + 2.0
        self.sphere = SphereCamera.from_camera(camera_params, margin_px=margin)
        self.grid = make_grid(params.n_points, camera_params.width_px, camera_params.height_px,
                              margin)
        self.grid_rays_b = self.sphere.rays_body(self.grid)
        self.cell_area_px2 = grid_cell_area_px2(params.n_points, camera_params.width_px,
                                                camera_params.height_px, margin)
        self.grid_solid_angle = self.sphere.solid_angle_per_px2(self.grid) * self.cell_area_px2
        self.corners = (CellCorners(params.n_points, camera_params.width_px,
                                    camera_params.height_px, margin, params.corner_block_px,
                                    params.corner_min_relative)
                        if params.features == "cells" else None)
        # The corners are half-resolution pixel centres (features.py): their body rays are a
        # table, looked up instead of undistorting ~200 points a frame (0.15 ms).
        self._corner_rays = None
        if self.corners is not None:
            hh, hw = self.corners.half_shape
            jj, ii = np.meshgrid(np.arange(hw), np.arange(hh))
            half = np.column_stack([jj.ravel(), ii.ravel()]).astype(np.float64)
            self._corner_rays = self.sphere.rays_body(2.0 * half).reshape(hh, hw, 3)
        self.eta = np.asarray(params.plane_normal_ned, dtype=float)
        if not abs(np.linalg.norm(self.eta) - 1.0) < 1e-6:
            raise ValueError(f"plane_normal_ned must be a unit vector, got {self.eta}")
        self.preprocess = Preprocessor(params.equalisation, params.blur_ksize)
        self.tracker = LucasKanade(params.lk_window_px, params.pyramid_levels,
                                   params.lk_max_iterations, params.lk_epsilon_px,
                                   params.lk_min_eigenvalue, params.fb_threshold_px)
        self._prev: tuple[Prepared, float, np.ndarray | None] | None = None
        self._signature: bytes | None = None

    def reset(self) -> None:
        self._prev = None
        self._signature = None

    def rays_of(self, pts: np.ndarray) -> np.ndarray:
        """Body rays (N, 3) of points from :meth:`features_of`."""
        if pts is self.grid:
            return self.grid_rays_b
        half = (pts * 0.5).astype(np.intp)         # exact: corners are (2 j, 2 i)
        return self._corner_rays[half[:, 1], half[:, 0]]

    def features_of(self, f: Prepared) -> np.ndarray:
        """The points (N, 2) float32 to track from frame ``f``."""
        if self.corners is None or self.params.estimator != "lsq":
            return self.grid
        return self.corners.detect(f.image)[0]

    def process(self, image, t_s: float, q_body_to_ned) -> FlowEstimate | None:
        """Flow between the previous frame and this one; None for the first frame.

        A frame identical to the previous one (a camera driver re-sending its last image
        under a new timestamp, as USB cameras do when a frame is late) would read as no
        motion at all: it is refused and the previous frame kept."""
        signature = _signature(image)
        if self._prev is not None and signature == self._signature:
            prev = self._prev[0]
            return FlowEstimate(float(t_s), None, False, "duplicate of the previous frame", 0, 0,
                                float("nan"), prev.texture, float(t_s) - self._prev[1],
                                self.params.estimator)
        cur = self.preprocess(image)
        q = unit_or_none(q_body_to_ned)
        prev, self._prev = self._prev, (cur, float(t_s), q)
        self._signature = signature
        if prev is None:
            return None
        return self.estimate(prev[0], cur, prev[1], float(t_s), prev[2], q)

    # -- the pure part: two prepared frames and their attitudes -> FlowEstimate ----------------
    def estimate(self, f0: Prepared, f1: Prepared, t0: float, t1: float, q0, q1) -> FlowEstimate:
        p = self.params
        dt = t1 - t0
        texture = min(f0.texture, f1.texture)
        tracked = (None, None)   # (points_px, next_points_px) once tracking has run

        def invalid(reason, n_tracked=0, n_inliers=0, rms=float("nan"), cond=float("nan"),
                    theta0=float("nan"), w_std=(float("nan"),) * 3):
            return FlowEstimate(0.5 * (t0 + t1), None, False, reason, int(n_tracked),
                                int(n_inliers), rms, texture, dt, p.estimator, cond, theta0,
                                tuple(w_std), *tracked)

        if not (np.isfinite(dt) and 0.0 < dt <= p.max_dt_s):
            return invalid(f"frame interval {dt:.4g} s outside (0, {p.max_dt_s}]")
        q0, q1 = unit_or_none(q0), unit_or_none(q1)
        if q0 is None or q1 is None:
            return invalid("no valid attitude at one of the capture times")
        for f in (f0, f1):
            if f.brightness < p.min_brightness:
                return invalid(f"frame too dark (mean {f.brightness:.1f})")
            if f.brightness > p.max_brightness:
                return invalid(f"frame saturated (mean {f.brightness:.1f})")
        if texture < p.min_texture:
            return invalid(f"textureless floor (texture {texture:.2f} < {p.min_texture})")

        r0 = quat.to_matrix(q0)
        d_r = quat.to_matrix(quat.mul(quat.conj(q0), q1))    # body t1 -> body t0
        pts0 = self.features_of(f0)
        if len(pts0) < p.min_inliers:
            return invalid(f"only {len(pts0)} cells hold a corner (< {p.min_inliers})")
        rays0 = self.rays_of(pts0)
        guess = None
        if p.predict_rotation:
            px, front = self.sphere.pixels_of_body_rays(rays0 @ d_r)
            w, h = self.camera.width_px, self.camera.height_px
            ok = (front & (px[:, 0] >= 0) & (px[:, 0] <= w - 1)
                  & (px[:, 1] >= 0) & (px[:, 1] <= h - 1))
            guess = np.where(ok[:, None], px, pts0).astype(np.float32)
        pts1, ok, _ = self.tracker.track(f0.image, f1.image, pts0, guess)
        n_tracked = int(ok.sum())
        tracked = (pts0[ok], pts1[ok])
        if n_tracked < p.min_inliers:
            return invalid(f"only {n_tracked} points tracked (< {p.min_inliers})", n_tracked)

        p_mid, p_dot = spherical_flow(rays0[ok], self.sphere.rays_body(tracked[1]), d_r, dt)
        rad_s_per_px = 1.0 / (self.camera.fx_px * dt)
        theta0 = float("nan")
        try:
            if p.estimator == "lsq":
                sol = lsq_estimate(p_mid, p_dot, r0, scale=p.robust_scale_px * rad_s_per_px,
                                   inlier_threshold=p.inlier_threshold_px * rad_s_per_px,
                                   iterations=p.irls_iterations, eta_ned=self.eta)
            else:
                theta0 = min(np.radians(p.cap_max_theta0_deg),
                             self.sphere.max_cap_half_angle(r0.T @ self.eta))
                if theta0 < np.radians(p.cap_min_theta0_deg):
                    return invalid(f"cap outside the field of view at this tilt (largest "
                                   f"{np.degrees(theta0):.1f} deg < {p.cap_min_theta0_deg} deg)",
                                   n_tracked, theta0=theta0)
                sol = cap_estimate(p_mid, p_dot, self.grid_solid_angle[ok], r0, theta0, self.eta,
                                   p_nodes=rays0[ok])
        except ValueError as exc:
            return invalid(str(exc), n_tracked, theta0=theta0)
        n_in = int(sol.inliers.sum())
        rms_px = sol.residual_rms / rad_s_per_px
        w_std = (tuple(float(x) for x in sol.w_std_ned) if sol.w_std_ned is not None
                 else (float("nan"),) * 3)
        max_rms_px = p.lsq_max_residual_px if p.estimator == "lsq" else p.max_residual_px
        bad = None
        if n_in < p.min_inliers:
            bad = f"only {n_in} inliers (< {p.min_inliers})"
        elif n_in < p.min_inlier_fraction * n_tracked and p.estimator == "lsq":
            bad = f"only {n_in} of {n_tracked} tracked points fit one motion"
        elif not rms_px <= max_rms_px:
            bad = f"residual {rms_px:.2f} px > {max_rms_px} px"
        elif not np.all(np.isfinite(sol.w_ned)):
            bad = "non-finite estimate"
        elif not max(w_std[0], w_std[1]) <= p.max_w_std_xy_1_s and p.estimator == "lsq":
            bad = f"lateral standard error {max(w_std[0], w_std[1]):.3f} 1/s > {p.max_w_std_xy_1_s}"
        elif not w_std[2] <= p.max_w_std_z_1_s and p.estimator == "lsq":
            bad = f"vertical standard error {w_std[2]:.3f} 1/s > {p.max_w_std_z_1_s}"
        if bad:
            return invalid(bad, n_tracked, n_in, rms_px, sol.condition, theta0, w_std)
        w_ned = np.array(sol.w_ned, dtype=float)
        w_ned.flags.writeable = False
        return FlowEstimate(0.5 * (t0 + t1), w_ned, True, "", n_tracked, n_in, rms_px, texture,
                            dt, p.estimator, sol.condition, theta0, w_std, *tracked)


def _signature(image) -> bytes:
    """A cheap fingerprint of a frame (every 8th pixel of every 4th row, ~5 us): a re-sent
    image matches exactly; two real frames never do (sensor noise alone differs)."""
    a = np.asarray(image)
    return a[::4, ::8].tobytes()


def flow_between(frame0, frame1, t0_s: float, t1_s: float, q0, q1,
                 camera_params: CameraParams = CameraParams(),
                 params: FlowParams = FlowParams()) -> FlowEstimate:
    """Pure form: the flow between two frames with their capture times and attitudes."""
    pipe = FlowPipeline(camera_params, params)
    return pipe.estimate(pipe.preprocess(frame0), pipe.preprocess(frame1), t0_s, t1_s, q0, q1)
