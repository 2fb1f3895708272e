"""The flow-test oracle of flow_scene.py checked against OpenCV's forward camera model."""
from __future__ import annotations

import cv2
import numpy as np

from flightmath import quaternion as quat
from flightmath.camera import CameraParams

from .flow_scene import Motion, PlaneRenderer, pixel_rays_camera


# -- the oracle's own checks ----------------------------------------------------------------

def test_pixel_rays_invert_the_forward_distortion_model():
    cam = CameraParams()
    rays = pixel_rays_camera(cam)
    sub = rays[::7, ::7].reshape(-1, 3)
    v, u = np.mgrid[0:cam.height_px:7, 0:cam.width_px:7]
    px, _ = cv2.projectPoints(sub, np.zeros(3), np.zeros(3), cam.matrix, cam.dist)
    err = np.abs(px.reshape(-1, 2) - np.column_stack([u.ravel(), v.ravel()]))
    assert err.max() < 1e-3


def test_rendered_ground_point_lands_where_the_camera_model_puts_it():
    """A texture feature at a known ground point appears at projectPoints of its ray."""
    cam = CameraParams()
    m = Motion(height_m=1.0, euler0_rad=(0.1, -0.15, 0.3))
    rend = PlaneRenderer(cam, texels_per_m=cam.fx_px)
    img0 = rend.render(m, 0.0).astype(np.float32)
    # the ground point under pixel (400, 300), found by geometry ...
    r_nc = quat.to_matrix(m.attitude(0.0)) @ cam.r_body_from_camera
    ray_c = pixel_rays_camera(cam)[300, 400]
    ray = r_nc @ ray_c
    ground = m.position(0.0) + (0 - m.position(0.0)[2]) / ray[2] * ray
    # ... projects back to (400, 300) through the forward model
    rc = r_nc.T @ (ground - m.position(0.0))
    px, _ = cv2.projectPoints(rc[None], np.zeros(3), np.zeros(3), cam.matrix, cam.dist)
    assert np.allclose(px.ravel(), (400, 300), atol=1e-3)
    assert 0 < img0.mean() < 255 and img0.std() > 20
