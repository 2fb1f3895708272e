"""The downward camera: intrinsics, distortion and mounting (thesis 3.2.3, 3.9).

Frames.  The camera frame is OpenCV's: x right in the image, y down in the
image, z along the optical axis.  The optical axis is body +z (down).  The
mounting is a rotation ``R_bc`` taking camera-frame vectors into the body
frame; the default puts the image top toward the nose, i.e. image up (-y_c)
is body +x, so ``x_c = y_b``, ``y_c = -x_b``, ``z_c = z_b``.  It is given as
Z-Y-X angles (roll, pitch, yaw of the camera frame relative to that default).

Pixels <-> rays use OpenCV's pinhole model with ``[k1, k2, p1, p2, k3]``
distortion (3.6)-(3.7), the same calls the ground station's pipeline makes
(``cv2.undistortPoints``, ``cv2.projectPoints``), so the renderer and the
estimator cannot disagree about the model.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .params import ConfigError, spec
from .quaternion import from_euler, to_matrix

# Camera frame -> body frame for the default mounting (image top toward the nose).
R_BODY_FROM_CAMERA_DEFAULT = np.array([[0.0, -1.0, 0.0],
                                       [1.0, 0.0, 0.0],
                                       [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class CameraParams:
    width_px: int = spec(640, ge=16, le=8192, unit="px")
    height_px: int = spec(480, ge=16, le=8192, unit="px")
    fx_px: float = spec(724.616, gt=1.0, le=1e5, unit="px", doc="(3.9)")
    fy_px: float = spec(724.616, gt=1.0, le=1e5, unit="px", doc="(3.9)")
    cx_px: float = spec(319.5, ge=0.0, le=8192.0, unit="px", doc="(3.9)")
    cy_px: float = spec(239.5, ge=0.0, le=8192.0, unit="px", doc="(3.9)")
    distortion: tuple[float, ...] = spec((-0.39385, -0.36887, 0.0, 0.0, 1.16185), length=5,
                                         ge=-100.0, le=100.0, doc="k1, k2, p1, p2, k3 (3.9)")
    frame_rate_hz: float = spec(25.0, gt=0.0, le=1000.0, unit="Hz", doc="thesis 5.2")
    mount_euler_deg: tuple[float, ...] = spec((0.0, 0.0, 0.0), length=3, ge=-180.0, le=180.0,
                                              unit="deg", doc="relative to image-top-to-nose")

    def __post_init__(self):
        if not (0 <= self.cx_px < self.width_px and 0 <= self.cy_px < self.height_px):
            raise ConfigError("", "cx_px", "the principal point must lie inside the image")

    @property
    def matrix(self) -> np.ndarray:
        """The camera matrix K (3.8)."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px],
                         [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        return np.asarray(self.distortion, dtype=float)

    @property
    def r_body_from_camera(self) -> np.ndarray:
        extra = to_matrix(from_euler(*np.radians(self.mount_euler_deg)))
        return R_BODY_FROM_CAMERA_DEFAULT @ extra


def pixels_to_rays(pixels, camera: CameraParams) -> np.ndarray:
    """Unit rays in the camera frame for distorted pixel coordinates (N, 2)."""
    import cv2
    pts = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
    und = cv2.undistortPoints(pts, camera.matrix, camera.dist).reshape(-1, 2)
    rays = np.column_stack([und, np.ones(len(und))])
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def rays_to_pixels(rays, camera: CameraParams) -> np.ndarray:
    """Distorted pixel coordinates (N, 2) of camera-frame rays with z > 0."""
    import cv2
    r = np.asarray(rays, dtype=np.float64).reshape(-1, 3)
    px, _ = cv2.projectPoints(r, np.zeros(3), np.zeros(3), camera.matrix, camera.dist)
    return px.reshape(-1, 2)
