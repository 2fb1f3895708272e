"""A test oracle for the flow pipeline: a textured plane seen by the thesis camera, from geometry.

Shared by the flow tests and benchmarks/bench_flow_pipeline.py; its own checks are in
test_flow_scene.py.

Independent of the pipeline: a pixel's ray is the inverse of OpenCV's *forward* distortion
model (``cv2.projectPoints``), found by iterating ``cv2.undistortPoints`` to convergence and
checked against ``projectPoints`` here to 1e-3 px; the ray goes through the camera mounting and
the vehicle attitude into NED, meets the plane, and the plane's texture is sampled there
(``cv2.remap``).  That is the homography of a plane through a pinhole camera composed with the
lens distortion in one resampling (warping to undistorted pixels first and then distorting
would crop the corners the barrel distortion brings into view).

Motion: constant velocity and body rate, ``P(t) = P0 + v t``, ``q(t) = q0 (x) exp(Omega t)``;
the plane ``z = z_p(t)`` translates with ``v_t`` and may heave ``A sin(2 pi f t)``.  The truth
is ``w(t) = (v - v_t(t)) / d(t)``, ``d = z_p - P_z`` (the plane's normal is ``e3``).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field

import cv2
import numpy as np

from flightmath import quaternion as quat
from flightmath.camera import CameraParams

CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 60, 1e-12)


@functools.lru_cache(maxsize=4)
def pixel_rays_camera(camera: CameraParams) -> np.ndarray:
    """Camera-frame unit rays (H, W, 3) of every distorted pixel centre."""
    v, u = np.mgrid[0:camera.height_px, 0:camera.width_px].astype(np.float64)
    pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    xy = cv2.undistortPoints(pts, camera.matrix, camera.dist, None, None,
                             criteria=CRITERIA).reshape(-1, 2)
    rays = np.column_stack([xy, np.ones(len(xy))])
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    return rays.reshape(camera.height_px, camera.width_px, 3)


@functools.lru_cache(maxsize=4)
def texture(seed: int = 7, size: int = 2048) -> np.ndarray:
    """A seeded multi-scale random texture (float32, grey levels about 20..235)."""
    rng = np.random.default_rng(seed)
    out = np.zeros((size, size), np.float32)
    for scale, amp in ((1, 1.0), (4, 0.8), (16, 0.6)):
        n = size // scale
        layer = rng.standard_normal((n, n)).astype(np.float32)
        layer = cv2.GaussianBlur(layer, (0, 0), 1.2)
        if scale > 1:
            layer = cv2.resize(layer, (size, size), interpolation=cv2.INTER_CUBIC)
        out += amp * layer / layer.std()
    out = (out - out.mean()) / out.std()
    return np.clip(127.5 + 45.0 * out, 0, 255).astype(np.float32)


@dataclass(frozen=True)
class Motion:
    height_m: float = 1.5                     # d at t = 0 (plane at z = 0, vehicle at -h)
    v_ned: tuple = (0.0, 0.0, 0.0)
    euler0_rad: tuple = (0.0, 0.0, 0.0)       # roll, pitch, yaw at t = 0
    omega_b: tuple = (0.0, 0.0, 0.0)
    v_plane_ned: tuple = (0.0, 0.0, 0.0)
    heave_amp_m: float = 0.0
    heave_hz: float = 0.0

    def position(self, t):
        return np.array([0.0, 0.0, -self.height_m]) + np.asarray(self.v_ned) * t

    def attitude(self, t):
        q0 = quat.from_euler(*self.euler0_rad)
        return quat.normalize(quat.mul(q0, quat.from_rotvec(np.asarray(self.omega_b, float) * t)))

    def plane_offset(self, t):
        """Displacement of the plane (and its texture) from t = 0."""
        off = np.asarray(self.v_plane_ned, float) * t
        off[2] += self.heave_amp_m * np.sin(2 * np.pi * self.heave_hz * t)
        return off

    def plane_velocity(self, t):
        vt = np.array(self.v_plane_ned, float)
        om = 2 * np.pi * self.heave_hz
        vt[2] += self.heave_amp_m * om * np.cos(om * t)
        return vt

    def true_w(self, t):
        d = self.plane_offset(t)[2] - self.position(t)[2]
        return (np.asarray(self.v_ned, float) - self.plane_velocity(t)) / d


@dataclass
class PlaneRenderer:
    camera: CameraParams = field(default_factory=CameraParams)
    texels_per_m: float = 500.0
    seed: int = 7
    noise_grey: float = 1.0

    def render(self, motion: Motion, t: float, rng: np.random.Generator | None = None):
        rays_c = pixel_rays_camera(self.camera)
        r_nc = quat.to_matrix(motion.attitude(t)) @ self.camera.r_body_from_camera
        rays = rays_c @ r_nc.T
        pos = motion.position(t)
        off = motion.plane_offset(t)
        dz = off[2] - pos[2]
        s = dz / rays[..., 2]
        if np.any(s <= 0):
            raise ValueError("the plane is not in view of every pixel")
        xn = pos[0] + s * rays[..., 0] - off[0]
        xe = pos[1] + s * rays[..., 1] - off[1]
        tex = texture(self.seed)
        c = tex.shape[0] / 2
        mx = (c + xe * self.texels_per_m).astype(np.float32)     # texture column: east
        my = (c - xn * self.texels_per_m).astype(np.float32)     # texture row: north up
        img = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
        if rng is not None and self.noise_grey > 0:
            img = img + rng.normal(0.0, self.noise_grey, img.shape).astype(np.float32)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def renderer_for(height_m: float, **kw) -> PlaneRenderer:
    """About one texel per image pixel at the centre at this height."""
    cam = kw.pop("camera", CameraParams())
    return PlaneRenderer(cam, texels_per_m=cam.fx_px / height_m, **kw)
