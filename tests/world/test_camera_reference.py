"""The fast renderer against a slow, straightforward one written here.

The reference casts every pixel's ray (OpenCV's ``undistortPoints`` for the lens, scipy's
``Rotation`` for the attitude), intersects it with the deck top and the floor in numpy,
and samples the textures bilinearly by the documented layout (north up, columns east,
the floor tile centred on the origin and repeating, the deck texture spanning the deck).
Smooth synthetic textures keep the mip level out of the comparison (the poses are low
enough for level 0 anyway); the deck is much brighter than the floor, so the rendered
deck mask is a threshold.
"""
import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flightmath.camera import CameraParams, pixels_to_rays
from flightmath.quaternion import from_euler
from firmware_sim.world.camera import Camera, DeckParams, EffectsParams, FloorParams, SceneParams
from firmware_sim.world.platform import Platform, PlatformParams

CAM = CameraParams()
FLOOR_TEXEL, FLOOR_N = 0.01, 512
DECK_N = 240


def floor_texture():
    r, c = np.mgrid[0:FLOOR_N, 0:FLOOR_N]
    k = 2 * np.pi / 128
    return np.rint(45 + 25 * np.sin(k * c) * np.cos(k * r + 0.7)).astype(np.uint8)


def deck_texture():
    r, c = np.mgrid[0:DECK_N, 0:DECK_N]
    return np.rint(205 + 35 * np.sin(2 * np.pi * c / 120) * np.sin(2 * np.pi * r / 80 + 0.3)).astype(np.uint8)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("tex")
    cv2.imwrite(str(d / "floor.png"), floor_texture())
    cv2.imwrite(str(d / "deck.png"), deck_texture())
    return SceneParams(floor=FloorParams(texture=str(d / "floor.png"), texel_m=FLOOR_TEXEL),
                       platform=DeckParams(texture=str(d / "deck.png")))


def bilinear(tex, x, y, wrap):
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    ax, ay = x - x0, y - y0
    rows, cols = tex.shape
    if wrap:
        xs, ys = [x0 % cols, (x0 + 1) % cols], [y0 % rows, (y0 + 1) % rows]
    else:
        xs = [np.clip(x0, 0, cols - 1), np.clip(x0 + 1, 0, cols - 1)]
        ys = [np.clip(y0, 0, rows - 1), np.clip(y0 + 1, 0, rows - 1)]
    t = tex.astype(float)
    top = t[ys[0], xs[0]] * (1 - ax) + t[ys[0], xs[1]] * ax
    bottom = t[ys[1], xs[0]] * (1 - ax) + t[ys[1], xs[1]] * ax
    return top * (1 - ay) + bottom * ay


def reference(position, roll, pitch, yaw, plat):
    """(image, deck mask): every pixel's ray cast against the deck top, then the floor."""
    h, w = CAM.height_px, CAM.width_px
    v, u = np.mgrid[0:h, 0:w]
    rays = pixels_to_rays(np.column_stack([u.ravel(), v.ravel()]).astype(float), CAM)
    r_nc = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix() @ CAM.r_body_from_camera
    d = rays @ r_nc.T
    p = np.asarray(position, float)
    height = float(plat.height_m(0.0))
    c_n, c_e = plat.params.centre_ned_m
    half = plat.params.half_size_m
    t_deck = (-height - p[2]) / d[:, 2]
    n, e = p[0] + t_deck * d[:, 0], p[1] + t_deck * d[:, 1]
    on = (d[:, 2] > 1e-3) & (np.abs(n - c_n) <= half) & (np.abs(e - c_e) <= half)
    texel = 2 * half / DECK_N
    deck = bilinear(deck_texture(), (e - (c_e - half)) / texel - 0.5, ((c_n + half) - n) / texel - 0.5,
                    wrap=False)
    t_floor = -p[2] / d[:, 2]
    n, e = p[0] + t_floor * d[:, 0], p[1] + t_floor * d[:, 1]
    floor = bilinear(floor_texture(), e / FLOOR_TEXEL + (FLOOR_N - 1) / 2,
                     (FLOOR_N - 1) / 2 - n / FLOOR_TEXEL, wrap=True)
    img = np.where(on, deck, floor)
    return img.reshape(h, w), on.reshape(h, w)


@pytest.mark.parametrize("position, roll, pitch, yaw", [
    ((0.1, -0.05, -1.5), 0.0, 0.0, 0.0),
    ((0.5, 0.3, -1.5), 0.05, -0.1, 0.3),           # the benchmark's hover: half the view
    ((-0.3, 0.2, -1.1), -0.2, 0.15, 2.4),
    ((0.0, 0.0, -0.8), 0.02, 0.03, 0.0),           # the deck fills the view
    ((3.0, -2.0, -1.8), 0.1, 0.05, -0.8),          # no deck in view
])
def test_render_matches_a_per_pixel_ray_cast(scene, position, roll, pitch, yaw):
    plat = Platform(PlatformParams(centre_ned_m=(0.05, -0.02), base_height_m=0.3))
    cam = Camera(CAM, scene, np.random.default_rng(0))
    img = cam.render(np.asarray(position, float), from_euler(roll, pitch, yaw), 0.0, plat)
    ref, on = reference(position, roll, pitch, yaw, plat)
    mask = img > 125
    union = np.count_nonzero(mask | on)
    if union:
        assert np.count_nonzero(mask & on) / union > 0.99
    else:
        assert not mask.any()
    # Away from the deck edge (where the renderer blends over about a pixel) the grey levels
    # agree to the 8-bit rounding (the fast renderer samples the same texels bilinearly).
    edge = cv2.dilate((on.astype(np.uint8) * 255), np.ones((5, 5), np.uint8)) != \
        cv2.erode((on.astype(np.uint8) * 255), np.ones((5, 5), np.uint8))
    diff = np.abs(img.astype(float) - ref)[~edge]
    assert diff.mean() < 0.35 and np.percentile(diff, 99.9) < 1.0, (diff.mean(), diff.max())


def test_effects_leave_the_geometry_alone_and_keep_their_statistics(scene):
    """Shadow and sensor run in one pass after the geometry: the noise has its std, the
    shadow darkens only where it is, in interpolated and exact segments alike."""
    plat = Platform(PlatformParams(base_height_m=0.3))
    pose = (np.array([0.5, 0.3, -1.5]), from_euler(0.05, -0.1, 0.3))
    clean = Camera(CAM, scene).render(*pose, 0.0, plat).astype(float)
    fx = EffectsParams(shadow_depth=0.5, shadow_semi_axes_m=(0.6, 0.6), shadow_softness_m=0.3,
                       shadow_start_ned_m=(0.5, 0.3), shadow_velocity_ned_m_s=(0.0, 0.0))
    shaded = Camera(CAM, SceneParams(floor=scene.floor, platform=scene.platform, effects=fx))
    img = shaded.render(*pose, 0.0, plat).astype(float)
    # The ellipse's centre is below the camera: the image centre is at depth 0.5 ...
    assert np.median(img[200:280, 280:360] / clean[200:280, 280:360]) == pytest.approx(0.5, abs=0.02)
    # ... and the factor never leaves [0.5, 1] (to 8-bit rounding).
    ratio = img / np.maximum(clean, 1)
    assert ratio.min() > 0.5 - 1.5 / 40 and ratio.max() < 1 + 1.0 / 40
    noisy = Camera(CAM, SceneParams(floor=scene.floor, platform=scene.platform,
                                    effects=EffectsParams(noise_sigma_grey=5.0)),
                   np.random.default_rng(3))
    frame = noisy.expose(*pose, np.zeros(3), np.zeros(3), 0.0, plat)
    diff = frame.image - clean
    assert diff.std() == pytest.approx(5.0, rel=0.03) and abs(diff.mean()) < 0.05
