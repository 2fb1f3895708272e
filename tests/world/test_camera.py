"""The camera renderer against independent geometry.

Oracles: world points are projected with scipy's ``Rotation`` for the
attitude, the documented mounting, and OpenCV's ``projectPoints``
(``rays_to_pixels``) for the lens; the renderer's image must show the
feature there.  Synthetic textures (image files) put bright dots and a white
deck at known places, using the documented layout (north up, columns east,
the floor tile centred on the origin, the deck texture spanning the deck).
"""
import math

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flightmath.camera import CameraParams, rays_to_pixels
from flightmath.quaternion import from_euler
from firmware_sim.world.camera import (Camera, DeckParams, EffectsParams, FloorParams, SceneParams,
                                       load_scene)
from firmware_sim.world.platform import Platform, PlatformParams

CAM = CameraParams()
F = CAM.fx_px
TEXEL = 0.005             # metres per floor texel in the synthetic floor
TILE = 801                # texels: 4.005 m, centre texel 400 at the origin
FLOOR_GREY, DOT_GREY = 60, 255
DOTS_NE = [(0.0, 0.0), (0.30, 0.0), (0.0, 0.45), (-0.40, -0.35), (0.55, 0.60), (-0.6, 0.5),
           (0.2, -0.25), (-0.15, 0.25), (0.12, 0.3), (-0.3, 0.05)]


def floor_texel(n, e):
    """(col, row) of the texel centred at (north, east) in the centred tile."""
    return e / TEXEL + (TILE - 1) / 2, (TILE - 1) / 2 - n / TEXEL


@pytest.fixture(scope="module")
def dot_floor(tmp_path_factory):
    img = np.full((TILE, TILE), FLOOR_GREY, np.uint8)
    for n, e in DOTS_NE:
        c, r = (int(round(v)) for v in floor_texel(n, e))
        img[r - 1:r + 2, c - 1:c + 2] = DOT_GREY
    path = tmp_path_factory.mktemp("tex") / "dots.png"
    cv2.imwrite(str(path), img)
    return str(path)


@pytest.fixture(scope="module")
def white_deck(tmp_path_factory):
    path = tmp_path_factory.mktemp("tex") / "white.png"
    cv2.imwrite(str(path), np.full((240, 240), 250, np.uint8))
    return str(path)


@pytest.fixture(scope="module")
def dot_camera(dot_floor):
    return Camera(CAM, SceneParams(floor=FloorParams(texture=dot_floor, texel_m=TEXEL)),
                  np.random.default_rng(0))


@pytest.fixture(scope="module")
def black_floor(tmp_path_factory):
    path = tmp_path_factory.mktemp("tex") / "black.png"
    cv2.imwrite(str(path), np.full((64, 64), 10, np.uint8))
    return str(path)


@pytest.fixture(scope="module")
def deck_camera(black_floor, white_deck):
    scene = SceneParams(floor=FloorParams(texture=black_floor, texel_m=0.01),
                        platform=DeckParams(texture=white_deck))
    return Camera(CAM, scene, np.random.default_rng(0))


def project(points_ned, position, roll=0.0, pitch=0.0, yaw=0.0, camera=CAM):
    """Oracle: distorted pixels of NED points seen from the pose."""
    r_nb = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    r_nc = r_nb @ camera.r_body_from_camera
    rays = (np.asarray(points_ned, float) - np.asarray(position, float)) @ r_nc
    assert np.all(rays[:, 2] > 0)
    return rays_to_pixels(rays, camera)


def render(cam, position, roll=0.0, pitch=0.0, yaw=0.0, t=0.0, platform=None):
    return cam.render(np.asarray(position, float), from_euler(roll, pitch, yaw), t, platform)


def blob_centroid(img, near, radius=9, background=FLOOR_GREY):
    u0, v0 = int(round(near[0])), int(round(near[1]))
    win = img[v0 - radius:v0 + radius + 1, u0 - radius:u0 + radius + 1].astype(float) - background
    win = np.clip(win, 0, None)
    win[win < 0.1 * win.max()] = 0
    vv, uu = np.mgrid[v0 - radius:v0 + radius + 1, u0 - radius:u0 + radius + 1]
    return np.array([(uu * win).sum() / win.sum(), (vv * win).sum() / win.sum()])


def dots_world():
    return np.array([[n, e, 0.0] for n, e in DOTS_NE])


@pytest.mark.parametrize("pose", [
    dict(position=(0.0, 0.0, -1.5)),
    dict(position=(0.1, -0.05, -1.2), roll=0.12, pitch=-0.08, yaw=0.6),
    dict(position=(-0.2, 0.1, -1.8), roll=-0.25, pitch=0.2, yaw=-2.5),
])
def test_floor_features_appear_where_the_pinhole_and_lens_put_them(dot_camera, pose):
    img = render(dot_camera, **pose)
    expected = project(dots_world(), **pose)
    seen = 0
    for px in expected:
        if not (12 <= px[0] < CAM.width_px - 12 and 12 <= px[1] < CAM.height_px - 12):
            continue
        found = blob_centroid(img, px)
        assert np.linalg.norm(found - px) < 0.5, (px, found)
        seen += 1
    assert seen >= 3


def test_a_known_length_spans_f_times_length_over_height(dot_camera):
    # Two dots 0.30 m apart on the north axis, camera straight down over their midpoint.
    h = 2.0
    img = render(dot_camera, (0.15, 0.0, -h))
    a = blob_centroid(img, (CAM.cx_px, CAM.cy_px + F * 0.15 / h))   # the dot at the origin (south)
    b = blob_centroid(img, (CAM.cx_px, CAM.cy_px - F * 0.15 / h))   # the dot 0.30 m north
    # Distortion 75 px off-centre: r_d = r (1 + k1 r^2 + ...), r = 0.075/2 -> 0.06 % here.
    r = 0.15 / h
    k1, k2, _, _, k3 = CAM.distortion
    radial = 1 + k1 * r**2 + k2 * r**4 + k3 * r**6
    assert abs(np.linalg.norm(a - b) - F * 0.30 / h * radial) < 0.3


def test_pure_yaw_rotates_the_image_about_the_principal_point(dot_camera):
    pos = (0.0, 0.0, -1.5)
    centre = np.array([CAM.cx_px, CAM.cy_px])
    base = render(dot_camera, pos)
    east = blob_centroid(base, project([[0.0, 0.45, 0.0]], pos)[0]) - centre
    assert east[0] > 100 and abs(east[1]) < 0.5      # image right is east at yaw 0
    for yaw in (0.3, -0.7, 1.9):
        img = render(dot_camera, pos, yaw=yaw)
        # Yaw psi turns the nose toward the east; a fixed point then sits at body
        # (x, y) = (e sin psi, e cos psi): image (x_c, y_c) = (y_b, -x_b), a rotation by -psi.
        c, s = math.cos(-yaw), math.sin(-yaw)
        predicted = centre + np.array([c * east[0] - s * east[1], s * east[0] + c * east[1]])
        found = blob_centroid(img, predicted)
        assert np.linalg.norm(found - predicted) < 0.5


def test_moving_north_moves_the_content_down_by_f_d_over_h(dot_camera):
    h, d = 1.5, 0.04
    before = blob_centroid(render(dot_camera, (0.0, 0.0, -h)), (CAM.cx_px, CAM.cy_px))
    after = render(dot_camera, (d, 0.0, -h))
    found = blob_centroid(after, before + [0.0, F * d / h])
    shift = found - before
    assert shift[1] == pytest.approx(F * d / h, abs=0.2) and abs(shift[0]) < 0.2


def crossings(row, level):
    """Sub-pixel positions where a 1-D profile crosses ``level``."""
    s = row.astype(float) - level
    idx = np.nonzero(np.sign(s[:-1]) != np.sign(s[1:]))[0]
    return idx + s[idx] / (s[idx] - s[idx + 1])


def deck_edges_along_row(position, height, half, centre, v):
    """Oracle: the u where the deck's west and east edges cross image row v."""
    us = []
    for e_edge in (centre[1] - half, centre[1] + half):
        n = np.linspace(centre[0] - half, centre[0] + half, 2001)
        pts = np.column_stack([n, np.full_like(n, e_edge), np.full_like(n, -height)])
        px = project(pts, position)
        order = np.argsort(px[:, 1])
        us.append(np.interp(v, px[order, 1], px[order, 0]))
    return us


def test_platform_edges_sit_where_projection_puts_them(deck_camera):
    plat = Platform(PlatformParams(centre_ned_m=(0.1, -0.05), base_height_m=0.3))
    pos = (0.05, 0.0, -2.5)
    img = render(deck_camera, pos, platform=plat)
    for v in (90, 120, 240, 330, 400):
        found = crossings(img[v], (10 + 250) / 2)
        expected = deck_edges_along_row(pos, 0.3, 0.6, (0.1, -0.05), v)
        assert len(found) == 2
        assert np.allclose(found, expected, atol=0.5), (v, found, expected)


def test_heaving_platform_changes_its_apparent_size(deck_camera):
    plat = Platform(PlatformParams(motion="sine", base_height_m=0.3, amplitude_m=0.1,
                                   frequency_hz=0.3))
    pos = (0.0, 0.0, -2.2)
    widths = {}
    for t in (0.0, 1 / 1.2, 2.5):          # height 0.3, 0.4 (a crest), 0.2 (a trough)
        h = float(plat.height_m(t))
        img = render(deck_camera, pos, t=t, platform=plat)
        found = crossings(img[int(CAM.cy_px)], 130)
        expected = deck_edges_along_row(pos, h, 0.6, (0.0, 0.0), CAM.cy_px)
        assert np.allclose(found, expected, atol=0.5)
        widths[round(h, 3)] = found[1] - found[0]
    assert widths[0.4] > widths[0.3] > widths[0.2]


def test_box_sides_are_drawn_only_from_outside_the_footprint(deck_camera):
    plat = Platform(PlatformParams(base_height_m=0.5))
    side = DeckParams().side_grey
    # 0.3 m north of the deck's north edge: the north face, between the projections of
    # its bottom and top edges, down the middle column.
    pos = (0.9, 0.0, -1.5)
    beside = render(deck_camera, pos, platform=plat)
    column = np.abs(beside[:, int(CAM.cx_px)].astype(int) - side) < 3
    bottom, top = project([[0.6, 0.0, 0.0], [0.6, 0.0, -0.5]], pos)[:, 1]
    rows = np.nonzero(column)[0]
    assert rows.min() == pytest.approx(bottom, abs=2) and rows.max() == pytest.approx(top, abs=2)
    above = render(deck_camera, (0.0, 0.0, -1.5), platform=plat)
    assert np.count_nonzero(np.abs(above.astype(int) - side) < 3) < 50


def test_nothing_behind_the_camera_is_drawn(dot_camera):
    # Rolled 70 deg: part of the view is above the horizon and must be background.
    img = render(dot_camera, (0.0, 0.0, -1.0), roll=math.radians(70))
    bg = SceneParams().background_grey
    r_nb = Rotation.from_euler("ZYX", [0, 0, math.radians(70)]).as_matrix()
    r_nc = r_nb @ CAM.r_body_from_camera
    from flightmath.camera import pixels_to_rays
    uv = np.array([[u, v] for v in range(0, 480, 40) for u in range(0, 640, 40)], float)
    down = (pixels_to_rays(uv, CAM) @ r_nc.T)[:, 2]
    vals = img[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    assert np.all(vals[down < -0.02] == bg)
    assert np.any(down < -0.02) and np.any(down > 0.02)


def test_floor_fills_the_view_at_30_degrees_tilt():
    cam = Camera(CAM, SceneParams(), np.random.default_rng(0))
    img = render(cam, (0.0, 0.0, -1.0), roll=math.radians(30), pitch=math.radians(10))
    assert img.std() > 15
    tiles = img.reshape(12, 40, 16, 40).std(axis=(1, 3))
    assert tiles.min() > 5          # textured everywhere: no background patches


def test_procedural_textures_are_seeded_and_textured():
    pose = ((0.3, 0.2, -1.2), from_euler(0.05, 0.02, 0.4))
    plat = Platform(PlatformParams())
    a = Camera(CAM, SceneParams(), np.random.default_rng(0)).render(*pose, 0.0, plat)
    b = Camera(CAM, SceneParams(), np.random.default_rng(5)).render(*pose, 0.0, plat)
    other = SceneParams(floor=FloorParams(seed=3), platform=DeckParams(seed=4))
    c = Camera(CAM, other, np.random.default_rng(0)).render(*pose, 0.0, plat)
    assert np.array_equal(a, b)
    assert np.mean(a != c) > 0.5
    # The deck is painted white, gray and black: its histogram has three peaks.
    deck = a[150:330, 200:440]
    hist = np.bincount(deck.ravel(), minlength=256)
    assert hist[200:256].sum() > 0.15 * deck.size and hist[0:50].sum() > 0.15 * deck.size


def test_scene_toml_loads_with_paths_relative_to_the_file(tmp_path, dot_floor):
    import shutil
    shutil.copy(dot_floor, tmp_path / "floor.png")
    (tmp_path / "scene.toml").write_text(
        '[floor]\ntexture = "floor.png"\ntexel_m = 0.005\n[effects]\nnoise_sigma_grey = 2.0\n')
    scene = load_scene(tmp_path / "scene.toml")
    assert scene.floor.texture == str(tmp_path / "floor.png")
    assert scene.effects.noise_sigma_grey == 2.0
    with pytest.raises(FileNotFoundError, match="nope.png"):
        Camera(CAM, SceneParams(floor=FloorParams(texture=str(tmp_path / "nope.png"))))


# ---- realism switches ---------------------------------------------------------------------
POSE = dict(position_ned_m=np.array([0.2, 0.1, -1.3]), q_body_to_ned=from_euler(0.03, -0.02, 0.5),
            velocity_ned_m_s=np.zeros(3), omega_body_rad_s=np.zeros(3))


def camera_with(seed=0, **effects):
    return Camera(CAM, SceneParams(effects=EffectsParams(**effects)), np.random.default_rng(seed))


@pytest.fixture(scope="module")
def clean_image():
    return camera_with().render(POSE["position_ned_m"], POSE["q_body_to_ned"], 0.0)


def test_sensor_noise_has_the_configured_std_and_repeats_from_the_seed(clean_image):
    cam = camera_with(noise_sigma_grey=4.0)
    f1 = cam.expose(**POSE, t_end_s=0.0)
    diff = f1.image.astype(float) - clean_image
    ok = (clean_image > 20) & (clean_image < 235)           # away from clipping
    assert diff[ok].std() == pytest.approx(4.0, rel=0.05) and abs(diff[ok].mean()) < 0.1
    f2 = cam.expose(**POSE, t_end_s=0.04)
    assert not np.array_equal(f1.image, f2.image)            # fresh noise each frame
    again = camera_with(noise_sigma_grey=4.0).expose(**POSE, t_end_s=0.0)
    assert np.array_equal(again.image, f1.image)


def test_brightness_and_contrast_drift_slowly_with_the_configured_spread(clean_image):
    cam = camera_with(drift_gain_sigma=0.1, drift_offset_sigma_grey=8.0, drift_tau_s=2.0)
    gains, offsets = [], []
    for k in range(3000):
        frame = cam.expose(**POSE, t_end_s=k * 0.04) if k % 500 == 0 else None
        if frame is None:
            cam._advance_drift(k * 0.04)
        g, b = cam.drift
        gains.append(g)
        offsets.append(b)
        if frame is not None:
            # The frame is the clean image through out = g (in - 128) + 128 + b.
            pred = np.clip(g * (clean_image - 128.0) + 128.0 + b, 0, 255)
            assert np.abs(frame.image - pred).max() <= 1.0
    gains, offsets = np.array(gains), np.array(offsets)
    assert np.std(gains) == pytest.approx(0.1, rel=0.35)
    assert np.std(offsets) == pytest.approx(8.0, rel=0.35)
    # Slow: an Ornstein-Uhlenbeck step over dt has std sigma sqrt(2 (1 - exp(-dt / tau))).
    assert np.std(np.diff(gains)) == pytest.approx(0.1 * math.sqrt(2 * (1 - math.exp(-0.02))),
                                                   rel=0.1)


def test_shadow_darkens_its_ellipse_and_moves_with_its_velocity(clean_image):
    p = POSE["position_ned_m"]
    cam = camera_with(shadow_depth=0.5, shadow_semi_axes_m=(0.3, 0.3), shadow_softness_m=0.05,
                      shadow_start_ned_m=(float(p[0]), float(p[1])), shadow_velocity_ned_m_s=(0.0, 1.0))
    img = cam.render(p, POSE["q_body_to_ned"], 0.0).astype(float)
    centre = img[220:260, 300:340] / np.maximum(clean_image[220:260, 300:340], 1)
    assert np.median(centre) == pytest.approx(0.5, abs=0.02)
    assert np.array_equal(img[:20, :20], clean_image[:20, :20])     # outside: untouched
    later = cam.render(p, POSE["q_body_to_ned"], 5.0)                 # centre 5 m east: gone
    assert np.array_equal(later, clean_image)


def test_motion_blur_smears_a_moving_view_only():
    sharp = camera_with().expose(**dict(POSE, velocity_ned_m_s=np.array([2.0, 0.0, 0.0])), t_end_s=1.0)
    blur = camera_with(exposure_s=0.02, blur_samples=6)
    still = blur.expose(**POSE, t_end_s=1.0)
    moving = blur.expose(**dict(POSE, velocity_ned_m_s=np.array([2.0, 0.0, 0.0])), t_end_s=1.0)

    def energy(img):
        return float(np.mean(np.abs(np.diff(img.astype(float), axis=0))))
    assert energy(still.image) == pytest.approx(energy(sharp.image), rel=0.03)
    assert energy(moving.image) < 0.8 * energy(sharp.image)
    assert moving.t_capture_s == pytest.approx(0.99)                # mid-exposure


def test_dropped_frames_are_counted_and_leave_gaps_in_seq():
    cam = camera_with(drop_prob=0.25)
    frames = [cam.expose(**POSE, t_end_s=k * 0.04) for k in range(200)]
    lost = sum(f is None for f in frames)
    assert 25 <= lost <= 75 and cam.counters["dropped"] == lost       # ~5 sigma
    kept = [f.seq for f in frames if f is not None]
    assert kept == [k for k, f in enumerate(frames) if f is not None]
    again = camera_with(drop_prob=0.25)
    assert [again.expose(**POSE, t_end_s=k * 0.04) is None for k in range(200)] == \
        [f is None for f in frames]


def test_capture_renders_the_world_truth_at_the_world_time():
    from firmware_sim.configs import load_sensors, load_vehicle, load_world
    from firmware_sim.world.world import World
    world = World(load_vehicle(), load_world(), load_sensors(), seed=0)
    for _ in range(3):
        world.step(np.full(4, 1000.0))
    cam = Camera(CAM, SceneParams(), np.random.default_rng(0))
    frame = cam.capture(world)
    assert frame.t_capture_s == pytest.approx(world.t_s) and frame.seq == 0
    tr = world.truth
    assert np.array_equal(frame.image, cam.render(tr.position_ned_m[-1], tr.q[-1], world.t_s,
                                                  world.platform))


def test_the_kernels_read_the_frame_vector_by_name_and_its_fields_tile_it():
    """``P`` is written by ``planes`` and read by ``kernels`` through the ``P_*`` offsets only
    (a raw index could silently disagree with the layout), and the offsets, in the order
    they are defined, tile ``P`` without gaps or overlaps (widths as documented)."""
    import inspect
    import re
    from firmware_sim.world.camera import kernels, planes
    for mod in (kernels, planes):
        raw = re.findall(r"\bP\[\s*\d", inspect.getsource(mod))
        assert not raw, (mod.__name__, raw)
    widths = {"P_F": 9, "P_D": 9, "P_HL": 3, "P_KI": 4, "P_SHF": 4, "P_SHD": 4}
    names = [n for n in vars(kernels) if re.fullmatch(r"P_[A-Z0-9]+", n) and n != "P_LEN"]
    at = 0
    for n in names:
        assert getattr(kernels, n) == at, n
        at += widths.get(n, 1)
    assert at == kernels.P_LEN
