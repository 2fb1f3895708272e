"""``groundstation calibrate camera`` on real photographs of chessboards from real cameras.

Three sets shipped under ``tests/data`` (provenance and licences in each folder's
README): OpenCV's stereo samples, the left and the right camera (640x480, 13
views each), and Udacity's lane-finding camera (1280x720; views with the board cut
off, one found only by the sector-based detector, one image of another size).

The oracle is plain OpenCV written here, as OpenCV's calibration tutorial does it:
``cv2.findChessboardCorners`` with its default flags, ``cv2.cornerSubPix`` with the
tutorial's 11x11 window, ``cv2.calibrateCamera`` with default flags, on every image
of the folder.  The tool must find the board in at least as many images, and its
camera must agree: focal lengths within 1 %, principal point within 3 px.

* On the same views (the photos both find), for every set.
* On each one's own choice of views (the tool drops blurred and near-duplicate
  views and adds those only the sector-based detector finds), for OpenCV's two
  cameras; for Udacity's, the focal lengths only.  Its views do not pin the
  principal point down to 3 px: the reference's own standard errors are 3.4 px
  (cx) and 2.6 px (cy) at 0.83 px RMS (the printed sheet is not flat), and
  leaving out its one steep close view (calibration3, which the tool calls
  blurred) moves plain OpenCV's cy by 24 px; the tool's choice (calibration3
  out, calibration4 in) lands 9 px (cx) and 13 px (cy) from it.  On the same
  views the two agree to a tenth of a pixel.

For OpenCV's left camera the values published with the samples
(``samples/data/left_intrinsics.yml``) are a further reference.
"""
from __future__ import annotations

import argparse
import re
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from flightmath.camera import CameraParams
from flightmath.params import load
from groundstation.calibrate import camera as calcam
from groundstation.calibrate import chessboard
from groundstation.calibrate.chessboard import CalibrationError, Pattern, ViewSelector

DATA = Path(__file__).resolve().parent.parent / "data"
SETS = {"opencv_left": DATA / "opencv_left", "opencv_right": DATA / "opencv_right",
        "udacity": DATA / "udacity_camera_cal"}
PATTERN, SQUARE = (9, 6), 0.025
# OpenCV samples/data/left_intrinsics.yml (13 views, CALIB_FIX_ASPECT_RATIO: fx = fy).
PUBLISHED_LEFT = dict(fx=535.91573396163199, fy=535.91573396163199,
                      cx=342.28315473308373, cy=235.57082909788173, rms=0.39259098975581364)


@dataclass(frozen=True)
class Reference:
    found: tuple[str, ...]           # file names with the board found
    fx: float
    fy: float
    cx: float
    cy: float
    rms: float
    std_cx: float                    # standard errors (calibrateCameraExtended)
    std_cy: float


def plain_opencv(folder: Path) -> Reference:
    """OpenCV's tutorial calibration, independent of the code under test."""
    obj = np.zeros((PATTERN[0] * PATTERN[1], 3), np.float32)
    obj[:, :2] = np.mgrid[0:PATTERN[0], 0:PATTERN[1]].T.reshape(-1, 2) * SQUARE
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)
    objs, imgs, found, size = [], [], [], None
    for path in sorted(folder.glob("*.jpg")):
        grey = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        size = size or grey.shape[::-1]
        ok, corners = cv2.findChessboardCorners(grey, PATTERN)
        if ok:
            objs.append(obj)
            imgs.append(cv2.cornerSubPix(grey, corners, (11, 11), (-1, -1), criteria))
            found.append(path.name)
    rms, k, _d, _r, _t, std, *_ = cv2.calibrateCameraExtended(objs, imgs, size, None, None)
    return Reference(tuple(found), k[0, 0], k[1, 1], k[0, 2], k[1, 2], rms,
                     float(std[2, 0]), float(std[3, 0]))


def parse(*argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="groundstation calibrate camera")
    calcam.add_arguments(parser)
    return parser.parse_args(list(argv))


def run_tool(folder: Path, tmp_path: Path, capsys, *extra) -> tuple[CameraParams, dict, float]:
    """The tool on a folder: its camera, each file's verdict line, its RMS."""
    out = tmp_path / "cam.toml"
    assert calcam.main(parse("--video", str(folder), "--pattern", "9x6", "--square", str(SQUARE),
                             "--out", str(out), *extra)) == 0
    text = capsys.readouterr().out
    verdicts = dict(re.findall(r"^frame \d+ \((\S+)\): (.*)$", text, re.M))
    rms = float(text.split("RMS reprojection error: ")[1].split()[0])
    return load(out, CameraParams), verdicts, rms


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SETS))
def test_the_tool_calibrates_real_cameras_as_plain_opencv_does(name, tmp_path, capsys):
    folder = SETS[name]
    ref = plain_opencv(folder)
    cam, verdicts, rms = run_tool(folder, tmp_path, capsys)
    n_files = len(list(folder.glob("*.jpg")))
    assert len(verdicts) == n_files                            # every photo got a verdict
    seen = [f for f, v in verdicts.items() if not v.startswith("rejected: not found")
            and not v.startswith("rejected: partial")]          # the whole board found
    kept = [f for f, v in verdicts.items() if v.startswith("view ")]
    print(f"\n{name}: board found by the tool in {len(seen)} of {n_files} photos "
          f"({len(kept)} kept), by plain OpenCV in {len(ref.found)}\n"
          f"  tool:   fx {cam.fx_px:8.3f}  fy {cam.fy_px:8.3f}  cx {cam.cx_px:7.3f}  "
          f"cy {cam.cy_px:7.3f}  RMS {rms:.3f} px\n"
          f"  OpenCV: fx {ref.fx:8.3f}  fy {ref.fy:8.3f}  cx {ref.cx:7.3f}  cy {ref.cy:7.3f}  "
          f"RMS {ref.rms:.3f} px (standard errors cx {ref.std_cx:.1f}, cy {ref.std_cy:.1f} px)",
          file=sys.stderr)
    assert set(ref.found) <= set(seen)
    assert len(kept) >= calcam.MIN_VIEWS
    assert abs(cam.fx_px / ref.fx - 1) < 0.01 and abs(cam.fy_px / ref.fy - 1) < 0.01
    if name != "udacity":      # Udacity's principal point is not determined to 3 px (docstring)
        assert abs(cam.cx_px - ref.cx) < 3 and abs(cam.cy_px - ref.cy) < 3
    assert rms < 1.0 and rms < 1.1 * ref.rms
    h, w = cv2.imread(str(folder / kept[0]), cv2.IMREAD_GRAYSCALE).shape
    assert (cam.width_px, cam.height_px) == (w, h)             # the size is the photos'


@pytest.mark.parametrize("name", sorted(SETS))
def test_on_the_same_real_views_the_tool_gives_plain_opencvs_camera(name, tmp_path, capsys):
    """Detection, refinement and fit alone: the photos both find, every one kept."""
    ref_all = plain_opencv(SETS[name])
    folder = tmp_path / "same"
    folder.mkdir()
    for f in ref_all.found:
        shutil.copy(SETS[name] / f, folder / f)
    ref = plain_opencv(folder)
    cam, verdicts, rms = run_tool(folder, tmp_path, capsys, "--max-edge-width", "100",
                                  "--min-shift", "0")
    assert sorted(f for f, v in verdicts.items() if v.startswith("view ")) == sorted(ref.found)
    print(f"\n{name}, the same {len(ref.found)} views: tool fx {cam.fx_px:.3f} fy {cam.fy_px:.3f} "
          f"cx {cam.cx_px:.3f} cy {cam.cy_px:.3f} RMS {rms:.3f}; OpenCV fx {ref.fx:.3f} "
          f"fy {ref.fy:.3f} cx {ref.cx:.3f} cy {ref.cy:.3f} RMS {ref.rms:.3f}", file=sys.stderr)
    assert abs(cam.fx_px / ref.fx - 1) < 0.01 and abs(cam.fy_px / ref.fy - 1) < 0.01
    assert abs(cam.cx_px - ref.cx) < 3 and abs(cam.cy_px - ref.cy) < 3


def test_opencv_left_camera_agrees_with_the_published_calibration(tmp_path, capsys):
    cam, _, _ = run_tool(SETS["opencv_left"], tmp_path, capsys)
    p = PUBLISHED_LEFT
    assert abs(cam.fx_px / p["fx"] - 1) < 0.01 and abs(cam.fy_px / p["fy"] - 1) < 0.01
    assert abs(cam.cx_px - p["cx"]) < 3 and abs(cam.cy_px - p["cy"]) < 3


@pytest.mark.slow
def test_udacity_reasons_are_the_photos_own(tmp_path, capsys):
    """Boards cut off by the image edge are partial; the one the classic detector misses is
    found by the sector-based one; the steep close view is blurred."""
    _, verdicts, _ = run_tool(SETS["udacity"], tmp_path, capsys)
    assert verdicts["calibration1.jpg"].startswith("rejected: partial")
    assert verdicts["calibration5.jpg"].startswith("rejected: partial")
    assert verdicts["calibration4.jpg"].startswith("view ")
    assert "sector-based detector" in verdicts["calibration4.jpg"]
    assert verdicts["calibration3.jpg"].startswith("rejected: blurred")
    assert not cv2.findChessboardCorners(
        cv2.imread(str(SETS["udacity"] / "calibration4.jpg"), cv2.IMREAD_GRAYSCALE), PATTERN)[0]


def test_a_fast_check_that_refuses_every_real_view_loses_none(tmp_path, capsys, monkeypatch):
    """Issue 17: CALIB_CB_FAST_CHECK refused all 25 of a real camera's photos.  With the
    fast check made to refuse everything, the full search still finds every board."""
    real = cv2.findChessboardCorners
    fast_calls = []

    def refusing(image, size, corners=None, flags=0):
        if flags & cv2.CALIB_CB_FAST_CHECK:
            fast_calls.append(1)
            return False, None
        return real(image, size, corners, flags)

    monkeypatch.setattr(chessboard.cv2, "findChessboardCorners", refusing)
    cam, verdicts, _ = run_tool(SETS["opencv_left"], tmp_path, capsys)
    kept = [v for v in verdicts.values() if v.startswith("view ")]
    assert len(fast_calls) >= 13
    assert len(kept) >= 12 and all("after the fast check refused" in v for v in kept)
    ref = plain_opencv(SETS["opencv_left"])
    assert abs(cam.fx_px / ref.fx - 1) < 0.01 and abs(cam.cx_px - ref.cx) < 3


def test_sharp_real_photos_pass_the_blur_limit_and_blurred_ones_do_not():
    """Real sharp photos measure 2.5-3.4 px (above OpenCV's ~3 px advice); a Gaussian blur
    of sigma 2 on them is refused."""
    sel = ViewSelector(Pattern(*PATTERN, SQUARE))
    widths = []
    for path in sorted(SETS["opencv_right"].glob("*.jpg")):
        grey = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        assert sel.offer(cv2.GaussianBlur(grey, (0, 0), 2.0), 0) == "blurred", path.name
        verdict = sel.offer(grey, len(widths) + 1)
        assert verdict in ("kept", "duplicate"), (path.name, sel.reason)
        widths.append(chessboard.edge_width_px(grey, sel.pattern,
                                               chessboard.detect_corners(grey, sel.pattern)))
    assert max(widths) > 3.0                  # the old 3 px limit would have refused some


def test_a_folder_of_real_photos_of_two_sizes_is_refused_naming_the_file(tmp_path):
    folder = tmp_path / "mixed"
    folder.mkdir()
    for name in ("calibration2.jpg", "calibration6.jpg"):
        shutil.copy(SETS["udacity"] / name, folder / name)
    shutil.copy(SETS["udacity"] / "odd_size" / "calibration7.jpg", folder / "calibration7.jpg")
    assert calcam.source_size(str(folder)) == (1280, 720)
    with pytest.raises(CalibrationError, match=r"is 1281x721 but the camera is 1280x720: image "
                                               r"file .*calibration7\.jpg is not the size of the "
                                               r"folder's first image calibration2\.jpg"):
        calcam.main(parse("--video", str(folder), "--out", str(tmp_path / "cam.toml")))
    assert not (tmp_path / "cam.toml").exists()
    with pytest.raises(CalibrationError, match=r"its frames are 1280x720, not 640x480"):
        calcam.main(parse("--video", str(folder), "--width", "640", "--height", "480"))


def test_too_few_real_views_says_how_many_and_what_to_do(tmp_path):
    folder = tmp_path / "few"
    folder.mkdir()
    for name in ("calibration1.jpg", "calibration2.jpg", "calibration5.jpg", "calibration6.jpg"):
        shutil.copy(SETS["udacity"] / name, folder / name)
    with pytest.raises(CalibrationError, match=r"only 2 usable chessboard views, need at least 6 "
                                               r"\(--min-views\); 4 frames: 2 views kept, 0 "
                                               r"blurred, 0 near-duplicate, 2 without the whole "
                                               r"board \(2 partial, 0 not found\).*To do: keep "
                                               r"the whole board inside the image.*more angles"):
        calcam.main(parse("--video", str(folder), "--out", str(tmp_path / "cam.toml")))
