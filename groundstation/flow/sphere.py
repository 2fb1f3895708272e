"""Pixels onto the unit sphere, solid angles, and spherical flow between two frames.

Thesis 2.3.2: a pinhole image is mapped numerically onto the sphere, ``p = P/|P|`` (2.37).
Here a distorted pixel becomes a camera-frame ray through ``cv2.undistortPoints`` (run to
convergence: its default of five fixed iterations leaves up to 0.01 px at the corners of this
strongly distorted lens) and then a body-frame ray through the mounting ``R_bc``
(``flightmath.camera``).

Spherical flow over one frame interval.  ``p0`` is a ray in body axes at ``t0``, ``p1`` the
same ground point's ray in body axes at ``t1``.  The attitude increment
``dq = q(t0)^-1 (x) q(t1)`` maps body-``t1`` vectors into body-``t0`` axes, so
``p1' = R(dq) p1`` is ``p1`` seen from axes that did not rotate.  In those fixed axes the
rotational term ``-Omega x p`` of (2.39) is gone *exactly* (whatever the rate did between the
frames), and what is left is the translational flow.  It is evaluated at the midpoint of the
arc, ``p_m = (p0 + p1')/|p0 + p1'|``, with the arc's own speed:

    p_dot(t_m) ~ (p1' - p0)/|p1' - p0| * 2 asin(|p1' - p0|/2) / dt,

which is tangent at ``p_m`` (``p1' - p0`` is orthogonal to ``p0 + p1'`` for unit vectors) and
second-order accurate in ``dt`` (the chord ``(p1' - p0)/dt`` is too, but its length is short
by ``(|dp|^2/24)``; the arc is exact for motion along a great circle).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from flightmath.camera import CameraParams

# Run undistortPoints to convergence (see the module docstring).
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-9)


def undistort_normalized(pixels, camera: CameraParams) -> np.ndarray:
    """Normalised undistorted image coordinates ``(x, y)`` (N, 2) of distorted pixels."""
    pts = np.ascontiguousarray(np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2))
    return cv2.undistortPoints(pts, camera.matrix, camera.dist, None, None,
                               criteria=UNDISTORT_CRITERIA).reshape(-1, 2)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@dataclass(frozen=True)
class SphereCamera:
    """The camera's geometry on the sphere, precomputed once per camera.

    ``r_bc`` takes camera-frame vectors into the body frame; ``border_rays_b`` are body-frame
    rays along the usable image border (inset by ``margin_px``), used to find the largest cap
    that fits in the field of view.
    """
    camera: CameraParams
    margin_px: float
    r_bc: np.ndarray
    border_rays_b: np.ndarray

    @classmethod
    def from_camera(cls, camera: CameraParams, margin_px: float = 10.0, border_samples: int = 64):
        w, h = camera.width_px, camera.height_px
        x0, y0, x1, y1 = margin_px, margin_px, w - 1 - margin_px, h - 1 - margin_px
        s = np.linspace(0.0, 1.0, border_samples)
        border = np.concatenate([np.column_stack([x0 + s * (x1 - x0), np.full_like(s, y0)]),
                                 np.column_stack([x0 + s * (x1 - x0), np.full_like(s, y1)]),
                                 np.column_stack([np.full_like(s, x0), y0 + s * (y1 - y0)]),
                                 np.column_stack([np.full_like(s, x1), y0 + s * (y1 - y0)])])
        r_bc = np.asarray(camera.r_body_from_camera, dtype=float)
        self = cls(camera, float(margin_px), r_bc, np.empty((0, 3)))
        object.__setattr__(self, "border_rays_b", self.rays_body(border))
        return self

    def rays_camera(self, pixels) -> np.ndarray:
        """Unit rays (N, 3) in the camera frame for distorted pixels (N, 2)."""
        xy = undistort_normalized(pixels, self.camera)
        return _unit(np.column_stack([xy, np.ones(len(xy))]))

    def rays_body(self, pixels) -> np.ndarray:
        """Unit rays (N, 3) in the body frame for distorted pixels (N, 2)."""
        return self.rays_camera(pixels) @ self.r_bc.T

    def pixels_of_body_rays(self, rays_b) -> tuple[np.ndarray, np.ndarray]:
        """Distorted pixels (N, 2) of body rays and a mask of rays in front of the camera."""
        rc = np.asarray(rays_b, dtype=float).reshape(-1, 3) @ self.r_bc
        front = rc[:, 2] > 0.05
        rc = np.where(front[:, None], rc, np.array([0.0, 0.0, 1.0]))
        px, _ = cv2.projectPoints(rc, np.zeros(3), np.zeros(3), self.camera.matrix,
                                  self.camera.dist)
        return px.reshape(-1, 2), front

    def solid_angle_per_px2(self, pixels, step_px: float = 0.5) -> np.ndarray:
        """Solid angle (sr) per square pixel at distorted pixels: ``|det d(x,y)/d(u,v)| /
        (1 + x^2 + y^2)^(3/2)``, the undistortion Jacobian by central differences."""
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        n = len(px)
        offs = np.array([[step_px, 0], [-step_px, 0], [0, step_px], [0, -step_px], [0, 0]])
        xy = undistort_normalized((px[None, :, :] + offs[:, None, :]).reshape(-1, 2),
                                  self.camera).reshape(5, n, 2)
        dxu = (xy[0] - xy[1]) / (2 * step_px)
        dxv = (xy[2] - xy[3]) / (2 * step_px)
        det = np.abs(dxu[:, 0] * dxv[:, 1] - dxu[:, 1] * dxv[:, 0])
        c = xy[4]
        return det / (1.0 + c[:, 0] ** 2 + c[:, 1] ** 2) ** 1.5

    def max_cap_half_angle(self, centre_b) -> float:
        """Half-angle (rad) of the largest cap about body direction ``centre_b`` that lies
        inside the usable image; 0 if the centre itself is outside it."""
        n = np.asarray(centre_b, dtype=float)
        n = n / np.linalg.norm(n)
        px, front = self.pixels_of_body_rays(n[None, :])
        m, cam = self.margin_px, self.camera
        u, v = px[0]
        if not (front[0] and m <= u <= cam.width_px - 1 - m and m <= v <= cam.height_px - 1 - m):
            return 0.0
        cosines = np.clip(self.border_rays_b @ n, -1.0, 1.0)
        return float(np.arccos(cosines.max()))


def spherical_flow(p0_b0: np.ndarray, p1_b1: np.ndarray, r_b0_from_b1: np.ndarray, dt_s: float):
    """Derotated translational flow on the sphere between two frames.

    ``p0_b0`` (N, 3) rays at ``t0`` in body-``t0`` axes, ``p1_b1`` (N, 3) the same points at
    ``t1`` in body-``t1`` axes, ``r_b0_from_b1 = R(q(t0)^-1 (x) q(t1))``.  Returns
    ``(p_mid, p_dot)`` in body-``t0`` axes (see the module docstring).
    """
    p1 = p1_b1 @ np.asarray(r_b0_from_b1).T
    chord = p1 - p0_b0
    p_mid = _unit(p0_b0 + p1)
    c = np.linalg.norm(chord, axis=1, keepdims=True)
    # arc / chord = 2 asin(c/2) / c, -> 1 as c -> 0.
    gain = np.where(c > 1e-12, 2.0 * np.arcsin(np.minimum(c, 2.0) / 2.0) / np.maximum(c, 1e-300),
                    1.0)
    return p_mid, chord * gain / dt_s
