"""``groundstation calibrate camera`` recovers the thesis camera (3.9) from rendered chessboards.

The views are rendered here, independently of the code under test: a
high-resolution board texture, seeded random board poses (tilts up to 40
degrees, the board anywhere in the image, the corners of the image included
so the strong radial terms are seen), and for every sub-pixel of the output
the inverse of the camera model: distorted pixel -> undistorted ray (OpenCV's
own model, thesis (3.6)-(3.7), inverted to convergence and checked by
projecting back) -> board plane -> texture (``cv2.remap``), 3x3 supersampled
for anti-aliasing, plus a little seeded sensor noise.

The thesis distortion ``[-0.39385, -0.36887, 0, 0, 1.16185]`` has a large k3.
Its radial map ``r_d = r (1 + k1 r^2 + k2 r^4 + k3 r^6)`` must be monotonic over
every radius the image holds, else a pixel has two rays and the renderer's
inverse is ambiguous; ``test_the_thesis_distortion_is_monotonic_over_the_image``
checks it, and every rendered board point is kept within the image corner's
radius.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

from flightmath.camera import CameraParams
from flightmath.params import load
from groundstation.calibrate import camera as calcam
from groundstation.calibrate.chessboard import (CalibrationError, Pattern, ViewSelector,
                                                corner_shift_px, parse_pattern)

TRUE = CameraParams()                       # the thesis camera (3.9), as in configs/camera.toml
W, H = TRUE.width_px, TRUE.height_px
K_TRUE, D_TRUE = TRUE.matrix, TRUE.dist
COLS, ROWS, SQUARE = 9, 6, 0.025            # inner corners, metres
SS = 3                                      # supersampling per axis
TEXELS_PER_SQUARE = 160
N_VIEWS = 22
SEED = 20140


# ---------------------------------------------------------------- the renderer (the oracle)

def radial_slope(r, dist):
    k1, k2, _, _, k3 = dist
    return 1 + 3 * k1 * r**2 + 5 * k2 * r**4 + 7 * k3 * r**6


def image_corner_radius() -> float:
    """Undistorted normalised radius of the image corner farthest from the principal point."""
    corners = np.array([[0, 0], [W - 1, 0], [0, H - 1], [W - 1, H - 1]], np.float64)
    und = undistort(corners)
    return float(np.linalg.norm(und, axis=1).max())


def distort(x, y, dist):
    """OpenCV's forward model on normalised coordinates, thesis (3.6)-(3.7)."""
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


def undistort(pixels: np.ndarray) -> np.ndarray:
    """Distorted pixels (N, 2) -> undistorted normalised (x, y) by Newton's method on
    (3.6)-(3.7), verified against OpenCV's own projection (cv2.projectPoints): back within 1e-4 px."""
    k1, k2, p1, p2, k3 = D_TRUE
    px = np.asarray(pixels, np.float64).reshape(-1, 2)
    xd = (px[:, 0] - TRUE.cx_px) / TRUE.fx_px
    yd = (px[:, 1] - TRUE.cy_px) / TRUE.fy_px
    x, y = xd.copy(), yd.copy()
    for _ in range(30):
        ex, ey = distort(x, y, D_TRUE)
        ex, ey = ex - xd, ey - yd
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
        drad = 2 * (k1 + 2 * k2 * r2 + 3 * k3 * r2**2)        # d radial / d r, over r
        a = radial + x * x * drad + 2 * p1 * y + 6 * p2 * x      # d xd / d x
        b = x * y * drad + 2 * p1 * x + 2 * p2 * y               # d xd / d y = d yd / d x
        d = radial + y * y * drad + 6 * p1 * y + 2 * p2 * x      # d yd / d y
        det = a * d - b * b
        dx, dy = (d * ex - b * ey) / det, (a * ey - b * ex) / det
        x, y = x - dx, y - dy
        if max(np.abs(dx).max(), np.abs(dy).max()) < 1e-12:
            break
    und = np.column_stack([x, y])
    check = slice(None, None, max(1, len(und) // 100_000))   # a spread sample is proof enough
    back, _ = cv2.projectPoints(np.column_stack([und[check], np.ones(len(und[check]))]),
                                np.zeros(3), np.zeros(3), K_TRUE, D_TRUE)
    err = np.abs(back.reshape(-1, 2) - px[check]).max()
    assert err < 1e-4, f"ray inversion did not converge: {err} px"
    return und


BORDER = 0.5                                # white border around the squares, in squares


def board_texture() -> tuple[np.ndarray, float]:
    """The board as a float32 grey texture and the board coordinate (m) of its outer edge.

    Board (0, 0) is the first inner corner, so the (COLS+1) x (ROWS+1) squares span
    [-SQUARE, COLS * SQUARE] in x (rows alike), with a BORDER-square white margin."""
    edge = -(1 + BORDER) * SQUARE
    n_x = round((COLS + 1 + 2 * BORDER) * TEXELS_PER_SQUARE)
    n_y = round((ROWS + 1 + 2 * BORDER) * TEXELS_PER_SQUARE)
    centres = lambda n: edge + (np.arange(n) + 0.5) * SQUARE / TEXELS_PER_SQUARE
    bx, by = np.meshgrid(centres(n_x), centres(n_y))
    a, b = np.floor(bx / SQUARE).astype(int) + 1, np.floor(by / SQUARE).astype(int) + 1
    inside = (a >= 0) & (a <= COLS) & (b >= 0) & (b <= ROWS)
    black = inside & ((a + b) % 2 == 0)
    return np.where(black, 35.0, 215.0).astype(np.float32), edge


class Renderer:
    """Renders the board seen by the true camera at pose (rvec, tvec) (board -> camera)."""

    background = 120.0

    def __init__(self):
        self.texture, self.edge_m = board_texture()
        u = (np.arange(W * SS) + 0.5) / SS - 0.5         # sub-pixel centres, OpenCV pixel coords
        v = (np.arange(H * SS) + 0.5) / SS - 0.5
        uu, vv = np.meshgrid(u, v)
        und = undistort(np.column_stack([uu.ravel(), vv.ravel()]))
        self.rays = np.dstack([und.reshape(H * SS, W * SS, 2),
                               np.ones((H * SS, W * SS, 1))])        # z = 1

    def render(self, rvec, tvec, rng) -> np.ndarray:
        R, _ = cv2.Rodrigues(np.asarray(rvec, float))
        t = np.asarray(tvec, float).ravel()
        # Only the board's bounding box needs rays (the rest is background).
        px, _ = cv2.projectPoints(board_outline_m(), rvec, t, K_TRUE, D_TRUE)
        (u0, v0), (u1, v1) = px.reshape(-1, 2).min(0) - 2, px.reshape(-1, 2).max(0) + 3
        u0, v0 = max(int(u0), 0), max(int(v0), 0)
        u1, v1 = min(int(u1), W), min(int(v1), H)
        rays = self.rays[v0 * SS:v1 * SS, u0 * SS:u1 * SS].reshape(-1, 3)
        n = R[:, 2]                                      # board normal in camera axes
        s = (n @ t) / (rays @ n)                         # ray depth to the board plane
        board = s[:, None] * (rays @ R) - R.T @ t        # R^T (s d - t): board coordinates
        scale = TEXELS_PER_SQUARE / SQUARE
        shape = ((v1 - v0) * SS, (u1 - u0) * SS)
        mx = ((board[:, 0] - self.edge_m) * scale - 0.5).reshape(shape)
        my = ((board[:, 1] - self.edge_m) * scale - 0.5).reshape(shape)
        mx[(s <= 0).reshape(shape)] = -1e6
        fine = cv2.remap(self.texture, mx.astype(np.float32), my.astype(np.float32),
                         cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=self.background)
        img = np.full((H, W), self.background)
        img[v0:v1, u0:u1] = cv2.resize(fine, (u1 - u0, v1 - v0),
                                       interpolation=cv2.INTER_AREA)   # SS x SS box mean
        img += rng.normal(0.0, 1.0, img.shape)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def board_outline_m() -> np.ndarray:
    """Points around the board's outer edge (the white border included), z = 0."""
    x0 = y0 = -(1 + BORDER) * SQUARE
    x1, y1 = (COLS + BORDER) * SQUARE, (ROWS + BORDER) * SQUARE
    t = np.linspace(0, 1, 25)
    edges = [np.column_stack([x0 + (x1 - x0) * t, np.full_like(t, y)]) for y in (y0, y1)]
    edges += [np.column_stack([np.full_like(t, x), y0 + (y1 - y0) * t]) for x in (x0, x1)]
    pts = np.vstack(edges)
    return np.column_stack([pts, np.zeros(len(pts))])


def inner_corners_m() -> np.ndarray:
    return Pattern(COLS, ROWS, SQUARE).object_points().astype(np.float64)


def random_poses(n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Seeded board poses: the whole board (border included) inside the image and inside the
    image corner's radius, tilted up to 40 degrees, turned in-plane up to 25 degrees, at
    0.3-0.75 m; every other one pushed toward the image's edges and corners, where the
    strong radial terms show.  Each pose's corners are at least 40 px (mean) from every
    earlier pose's, so the views are distinct."""
    rng = np.random.default_rng(seed)
    outline, corners = board_outline_m(), inner_corners_m()
    centre_m = np.array([(COLS - 1) * SQUARE / 2, (ROWS - 1) * SQUARE / 2, 0.0])
    r_max = image_corner_radius()
    # The undistorted image through its edge midpoints: inside the (pincushion) undistorted
    # image, so a board placed within it fits; the exact test below decides.
    mid = undistort(np.array([[3, TRUE.cy_px], [W - 4, TRUE.cy_px],
                              [TRUE.cx_px, 3], [TRUE.cx_px, H - 4]]))
    lo, hi = np.array([mid[0, 0], mid[2, 1]]), np.array([mid[1, 0], mid[3, 1]])
    poses, seen = [], []
    while len(poses) < n:
        tilt = np.radians(rng.uniform(0, 40))
        axis = rng.uniform(0, 2 * np.pi)
        spin = np.radians(rng.uniform(-25, 25))
        r_tilt, _ = cv2.Rodrigues(tilt * np.array([np.cos(axis), np.sin(axis), 0.0]))
        r_spin, _ = cv2.Rodrigues(np.array([0.0, 0.0, spin]))
        R = r_tilt @ r_spin
        z = rng.uniform(0.3, 0.75)
        t0 = np.array([0.0, 0.0, z]) - R @ centre_m
        pts = outline @ R.T + t0
        if np.any(pts[:, 2] <= 0.05):
            continue
        xy = pts[:, :2] / pts[:, 2:]
        room_lo, room_hi = lo - xy.min(0), hi - xy.max(0)   # shifts that keep it inside
        if np.any(room_lo > room_hi):
            continue                                         # too large at this depth
        if len(poses) % 2:                                   # toward an edge or corner
            ends = np.where(rng.integers(0, 2, 2) == 1, room_hi, room_lo)
            shift = ends + rng.uniform(-0.15, 0.15, 2) * (hi - lo)
        else:
            shift = rng.uniform(room_lo, room_hi)
        t = t0 + np.append(shift * z, 0.0)
        cam_pts = outline @ R.T + t
        if np.linalg.norm(cam_pts[:, :2] / cam_pts[:, 2:], axis=1).max() >= 0.98 * r_max:
            continue                                         # outside the image's radius
        rvec, _ = cv2.Rodrigues(R)
        px, _ = cv2.projectPoints(outline, rvec, t, K_TRUE, D_TRUE)
        px = px.reshape(-1, 2)
        if px.min() < 3 or px[:, 0].max() > W - 4 or px[:, 1].max() > H - 4:
            continue
        cpx, _ = cv2.projectPoints(corners, rvec, t, K_TRUE, D_TRUE)
        cpx = cpx.reshape(-1, 2)
        if any(corner_shift_px(cpx, s) < 40 for s in seen):
            continue
        seen.append(cpx)
        poses.append((rvec.ravel(), t))
    return poses


@pytest.fixture(scope="module")
def renderer():
    return Renderer()


@pytest.fixture(scope="module")
def views(renderer):
    """N_VIEWS rendered frames (uint8) with their true corner pixels."""
    rng = np.random.default_rng(SEED + 1)
    out = []
    for rvec, tvec in random_poses(N_VIEWS, SEED):
        img = renderer.render(rvec, tvec, rng)
        px, _ = cv2.projectPoints(inner_corners_m(), rvec, tvec, K_TRUE, D_TRUE)
        out.append((img, px.reshape(-1, 2)))
    return out


def covered_radius(views) -> float:
    """The largest undistorted normalised radius any true corner of the views has."""
    return float(np.linalg.norm(undistort(np.vstack([px for _, px in views])), axis=1).max())


def write_folder(folder, images) -> None:
    folder.mkdir()
    for i, img in enumerate(images):
        assert cv2.imwrite(str(folder / f"view{i}.png"), img)


def parse(*argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="groundstation calibrate camera")
    calcam.add_arguments(parser)
    return parser.parse_args(list(argv))


# ---------------------------------------------------------------- the tests

def test_the_thesis_distortion_is_monotonic_over_the_image():
    r_max = image_corner_radius()
    r = np.linspace(0, 1.2 * r_max, 2001)
    assert radial_slope(r, D_TRUE).min() > 0.5          # no fold, with room to spare
    assert 0.6 < r_max < 0.7                             # corner at ~0.65: strong barrel


@pytest.mark.slow
def test_the_renderer_puts_the_corners_where_the_model_says(views):
    """The oracle's own check: corners found in a rendered view sit on the projected truth."""
    pattern = Pattern(COLS, ROWS, SQUARE)
    from groundstation.calibrate.chessboard import detect_corners
    errs = []
    for img, truth in views[:4]:
        found = detect_corners(img, pattern)
        assert found is not None
        errs.append(min(np.abs(found - truth).max(), np.abs(found - truth[::-1]).max()))
    assert max(errs) < 0.25, errs


@pytest.mark.slow
def test_calibration_recovers_the_thesis_camera(tmp_path, views, capsys):
    images = [img for img, _ in views]
    blurred = cv2.GaussianBlur(images[0], (0, 0), 2.5)
    folder = tmp_path / "frames"
    write_folder(folder, images + [blurred, images[1].copy()])
    out = tmp_path / "cam.toml"
    t0 = time.perf_counter()
    assert calcam.main(parse("--video", str(folder), "--pattern", "9x6", "--square", "0.025",
                             "--out", str(out))) == 0
    elapsed = time.perf_counter() - t0
    text = capsys.readouterr().out
    assert f"{N_VIEWS + 2} frames: {N_VIEWS} views kept, 1 blurred, 1 near-duplicate, " \
           f"0 without the whole board" in text, text

    cam = load(out, CameraParams)                       # the project's own strict loader
    assert abs(cam.fx_px / TRUE.fx_px - 1) < 0.01 and abs(cam.fy_px / TRUE.fy_px - 1) < 0.01
    assert abs(cam.cx_px - TRUE.cx_px) < 2 and abs(cam.cy_px - TRUE.cy_px) < 2
    assert (cam.width_px, cam.height_px) == (W, H)
    assert cam.frame_rate_hz == TRUE.frame_rate_hz and cam.mount_euler_deg == TRUE.mount_euler_deg
    rms = float(text.split("RMS reprojection error: ")[1].split()[0])
    assert rms < 0.3
    # The distortion: compare the models, not the (correlated) k2, k3: over the radii the
    # views' corners reach, the fitted radial map (3.6) puts each ray within 0.5 px of truth.
    r = np.linspace(0, covered_radius(views), 200)
    k1, k2, _, _, k3 = cam.distortion
    fit = r * (1 + k1 * r**2 + k2 * r**4 + k3 * r**6) * cam.fx_px
    true = r * (1 + D_TRUE[0] * r**2 + D_TRUE[1] * r**4 + D_TRUE[4] * r**6) * TRUE.fx_px
    assert np.abs(fit - true).max() < 0.5
    assert abs(cam.distortion[2]) < 1e-3 and abs(cam.distortion[3]) < 1e-3
    picture = cv2.imread(str(tmp_path / "cam_undistorted.png"))
    assert picture is not None and picture.shape == (H, 2 * W, 3)
    print(f"\nrecovered: fx {cam.fx_px - TRUE.fx_px:+.3f} fy {cam.fy_px - TRUE.fy_px:+.3f} "
          f"cx {cam.cx_px - TRUE.cx_px:+.3f} cy {cam.cy_px - TRUE.cy_px:+.3f} px, RMS {rms:.4f} px, "
          f"dist {np.round(cam.distortion, 5).tolist()}, calibration {elapsed:.1f} s",
          file=sys.stderr)


@pytest.mark.slow
def test_a_video_file_works_and_its_repeated_frames_are_near_duplicates(tmp_path, views):
    """A video holds each pose for many frames; only the first of each is kept."""
    path = tmp_path / "board.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (W, H), True)
    assert writer.isOpened()
    n = 12
    for img, _ in views[:n]:
        for _ in range(3):
            writer.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    writer.release()
    out = tmp_path / "cam.toml"
    picture = tmp_path / "pic.png"
    base = tmp_path / "base.toml"             # what the fit cannot know comes from --base
    base.write_text("frame_rate_hz = 30.0\nmount_euler_deg = [0.0, 0.0, 90.0]\n")
    assert calcam.main(parse("--video", str(path), "--out", str(out), "--picture", str(picture),
                             "--base", str(base), "--min-views", "10",
                             "--max-views", "11")) == 0
    cam = load(out, CameraParams)
    assert cam.frame_rate_hz == 30.0 and cam.mount_euler_deg == (0.0, 0.0, 90.0)
    assert abs(cam.fx_px / TRUE.fx_px - 1) < 0.01 and abs(cam.cx_px - TRUE.cx_px) < 2
    assert cv2.imread(str(picture)) is not None
    # --max-views 11 stops the read at the 11th kept view: 10 poses x 3 frames + 1.
    assert "31 frames: 11 views kept, 0 blurred, 20 near-duplicate" in out.read_text()


@pytest.mark.slow
def test_too_few_views_is_an_error_that_writes_nothing(tmp_path, views):
    folder = tmp_path / "few"
    write_folder(folder, [img for img, _ in views[:4]] + [views[0][0]])
    out = tmp_path / "cam.toml"
    out.write_text("# the previous calibration\n")
    with pytest.raises(CalibrationError, match=r"only 4 usable chessboard views, need at least "
                                               r"6 \(--min-views\).*5 frames: 4 views kept, 0 "
                                               r"blurred, 1 near-duplicate, 0 without the whole "
                                               r"board.*To do: .*more angles.*image's corners"):
        calcam.main(parse("--video", str(folder), "--out", str(out)))
    assert out.read_text() == "# the previous calibration\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cam.toml", "few"]


def test_images_without_a_board_are_counted_and_refused(tmp_path):
    rng = np.random.default_rng(SEED + 2)
    noise = [cv2.GaussianBlur(rng.integers(0, 256, (H, W), dtype=np.uint8), (0, 0), s)
             for s in (0.5, 2.0, 6.0)]
    folder = tmp_path / "empty"
    write_folder(folder, noise)
    with pytest.raises(CalibrationError, match=r"only 0 usable.*3 frames: 0 views kept, "
                                               r"0 blurred, 0 near-duplicate, "
                                               r"3 without the whole board"):
        calcam.main(parse("--video", str(folder), "--out", str(tmp_path / "cam.toml")))
    assert not (tmp_path / "cam.toml").exists()


@pytest.mark.parametrize("bad", ["9-6", "9x", "x6", "nine", "1x6", "6x6"])
def test_a_bad_pattern_is_refused(tmp_path, bad):
    with pytest.raises(CalibrationError, match=r"--pattern"):
        calcam.main(parse("--video", str(tmp_path), "--pattern", bad))
    with pytest.raises(ValueError, match=r"--pattern: expected COLSxROWS like 9x6, got '9-6'"):
        parse_pattern("9-6")
    assert parse_pattern(" 7X5 ") == (7, 5)


def test_a_source_that_cannot_be_opened_is_named(tmp_path):
    with pytest.raises(CalibrationError, match=r"cannot open --video .*nothing\.avi"):
        calcam.main(parse("--video", str(tmp_path / "nothing.avi")))
    with pytest.raises(CalibrationError, match=r"--square"):
        calcam.main(parse("--video", str(tmp_path), "--square", "-1"))


@pytest.mark.slow
def test_the_frame_size_is_the_sources_and_width_height_only_check_it(tmp_path, views):
    """A folder says its size; --width/--height that disagree, or an image of another size
    among the others, are errors naming the sizes and the file."""
    folder = tmp_path / "small"
    write_folder(folder, [cv2.resize(views[0][0], (320, 240))])
    assert calcam.source_size(str(folder)) == (320, 240)
    with pytest.raises(CalibrationError, match=r"small: its frames are 320x240, not 640x480 as "
                                               r"--width says"):
        calcam.main(parse("--video", str(folder), "--width", "640", "--height", "480"))
    with pytest.raises(CalibrationError, match=r"only 1 usable"):      # read at 320x240
        calcam.main(parse("--video", str(folder), "--width", "320", "--height", "240",
                          "--out", str(tmp_path / "cam.toml")))
    mixed = tmp_path / "mixed"
    write_folder(mixed, [views[0][0], views[1][0], cv2.resize(views[2][0], (320, 240))])
    with pytest.raises(CalibrationError, match=r"320x240 but the camera is 640x480: image file "
                                               r".*view2\.png is not the size of the folder's "
                                               r"first image view0\.png"):
        calcam.main(parse("--video", str(mixed)))
    (mixed / "view2.png").write_bytes(b"not a png")
    with pytest.raises(CalibrationError, match=r"view2\.png could not be decoded"):
        calcam.main(parse("--video", str(mixed)))
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("no images here")
    with pytest.raises(CalibrationError, match=r"cannot open --video .*empty.*holds no image"):
        calcam.main(parse("--video", str(empty)))


@pytest.mark.slow
def test_the_selector_keeps_sharp_new_views_only(views):
    """Blur is judged before novelty: a blurred copy of a kept view counts as blurred."""
    sel = ViewSelector(Pattern(COLS, ROWS, SQUARE))
    img = views[2][0]
    shifted = np.roll(img, 8, axis=1)                    # 8 px: still a near-duplicate
    assert sel.offer(img, 0) == "kept"
    assert sel.offer(cv2.GaussianBlur(img, (0, 0), 2.5), 1) == "blurred"
    assert sel.offer(shifted, 2) == "duplicate"
    assert sel.offer(views[3][0], 3) == "kept"
    assert sel.offer(np.full_like(img, 128), 4) == "no_board"
    assert sel.views[0].edge_width_px < 3.0
    assert [v.seq for v in sel.views] == [0, 3]


@pytest.mark.slow
def test_the_groundstation_command_line_runs_it(tmp_path, views):
    """End to end through ``groundstation calibrate camera`` (the CLI's wiring)."""
    folder = tmp_path / "frames"
    write_folder(folder, [img for img, _ in views[:12]])
    out = tmp_path / "cam.toml"
    cmd = [sys.executable, "-m", "groundstation.cli", "calibrate", "camera", "--video",
           str(folder), "--pattern", "9x6", "--square", "0.025", "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "RMS reprojection error" in done.stdout
    assert abs(load(out, CameraParams).fx_px / TRUE.fx_px - 1) < 0.01
    assert (tmp_path / "cam_undistorted.png").is_file()
    bad = subprocess.run(cmd[:-6] + ["--pattern", "9-6"], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2
    assert "groundstation: --pattern: expected COLSxROWS like 9x6, got '9-6'" in bad.stderr
