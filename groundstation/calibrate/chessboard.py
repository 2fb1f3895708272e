"""Chessboard camera calibration, the pure part: which views to keep, and the fit.

Thesis 3.2.3 calibrates the camera "based on the documentation provided for
OpenCV": views of a chessboard, corners found in each, then the pinhole
matrix (3.8) and the distortion ``[k1, k2, p1, p2, k3]`` of (3.6)-(3.7) fitted
to all of them.  This module does the same with OpenCV, and adds what makes a
calibration from a *video* trustworthy: a video holds hundreds of nearly
identical and often motion-blurred frames, and both kinds hurt the fit (blur
moves the corners; duplicates weight one pose many times without adding
information).  So every frame passes three tests, in this order:

1. **board**: the whole board must be found.  ``cv2.findChessboardCorners`` runs
   first with ``CALIB_CB_FAST_CHECK`` as a pre-filter; the fast check rejects real
   photographs that hold a board (uneven light, JPEG, a printed board's sheen), so
   its rejection is never final: the same detector runs again without it, and
   then the sector-based ``cv2.findChessboardCornersSB`` (exhaustive, accurate),
   which finds boards the classic one misses (blur, strong perspective).  The
   corners of either are refined with ``cv2.cornerSubPix``.  When neither finds
   the whole board, ``findChessboardCornersSB`` with ``CALIB_CB_LARGER`` on a
   small 4x3 pattern tells a board that is only partly in view (*partial*) from
   no board at all (*not found*): the grid it sees must have board-like edges
   and contrast, or it is texture;
2. **sharp**: the board's edge width from ``cv2.estimateChessboardSharpness``
   (pixels for the 10 %-90 % rise from a black to a white square) is at most
   ``max_edge_width_px``.  A perfectly focused, anti-aliased rendered edge
   measures ~1.7 px, and a Gaussian blur of sigma s adds about 2.6 s in
   quadrature (rendered boards: 3.1 px at s = 1, 5.4 px at s = 2, 6.7 px at
   s = 2.5).  Real cameras measure more on their *sharp* photos: OpenCV's own
   sample views (two 640x480 cameras, JPEG) measure 2.5-3.4 px.  OpenCV's
   advice of ~3 px rejected half of those, so the limit is 5 px: it passes a
   sharp real photo and up to about 1.7 px of blur, and refuses a sharp real
   photo blurred by sigma 2 (~6 px).  The measure is the board's own, so it does
   not depend on scene texture or on how much of the image the board fills
   (which a whole-image Laplacian variance would);
3. **new**: the mean distance between its corners and those of every view
   already kept is at least ``min_shift_px`` (also against the reversed corner
   order: OpenCV may number a board turned by 180 degrees from the other end).

No I/O here: frames come in as arrays, results go out as dataclasses.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import cv2
import numpy as np

# Blur threshold for estimateChessboardSharpness's edge width (module docstring).
MAX_EDGE_WIDTH_PX = 5.0
# Near-duplicate threshold: mean corner displacement against every kept view.
MIN_SHIFT_PX = 15.0

_CLASSIC_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
_SB_FLAGS = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
# "Partly in view": a grid of at least this many inner corners seen by
# findChessboardCornersSB(CALIB_CB_LARGER), with edges no wider than twice the blur
# limit and black-to-white contrast of at least _PARTIAL_MIN_CONTRAST grey levels
# (smoothed noise makes grids of 12-18 "corners" with 15-25 px edges and ~70-130
# levels; a real board cut by the image edge measures 5-6 px and ~190 levels).
_PARTIAL_PATTERN = (4, 3)
_PARTIAL_MIN_CONTRAST = 100.0
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
_CALIB_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 200, 1e-12)


class CalibrationError(ValueError):
    """The calibration cannot be done as asked; the message says why."""


def parse_pattern(text: str) -> tuple[int, int]:
    """``"9x6"`` -> ``(9, 6)``: inner corners per row (columns) and per column (rows)."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(text))
    if not m:
        raise CalibrationError(f"--pattern: expected COLSxROWS like 9x6, got {text!r}")
    cols, rows = int(m[1]), int(m[2])
    if cols < 2 or rows < 2:
        raise CalibrationError(f"--pattern: a chessboard needs at least 2x2 inner corners, "
                               f"got {text!r}")
    if cols == rows:
        # A square pattern has no orientation: corner numbering could turn by 90 degrees.
        raise CalibrationError(f"--pattern: use a board with unequal sides (like 9x6), "
                               f"got {text!r}")
    return cols, rows


@dataclass(frozen=True)
class Pattern:
    """A chessboard: ``cols`` x ``rows`` inner corners, squares of ``square_m`` metres."""
    cols: int
    rows: int
    square_m: float

    def __post_init__(self):
        if not (math.isfinite(self.square_m) and self.square_m > 0):
            raise CalibrationError(f"--square: expected a positive size in metres, "
                                   f"got {self.square_m!r}")

    @property
    def size(self) -> tuple[int, int]:
        return self.cols, self.rows

    @property
    def count(self) -> int:
        return self.cols * self.rows

    def object_points(self) -> np.ndarray:
        """Corner positions on the board plane (z = 0), row by row as OpenCV numbers them."""
        j, i = np.mgrid[0:self.rows, 0:self.cols]
        pts = np.column_stack([i.ravel(), j.ravel(), np.zeros(self.count)]) * self.square_m
        return pts.astype(np.float32)


@dataclass(frozen=True)
class View:
    """One kept frame: its index in the source, refined corners (N, 2), edge width (px)."""
    seq: int
    corners: np.ndarray
    edge_width_px: float


@dataclass(frozen=True)
class Detection:
    """What the detectors saw in one frame.

    ``corners`` (N, 2) float32 refined to sub-pixel when the whole board was found,
    else None; ``detector`` names the detector that found it (``classic``,
    ``classic, after the fast check refused`` or ``sector-based``); ``partial`` is
    the number of inner corners of a board only partly in view (0: none seen).
    """
    corners: np.ndarray | None
    detector: str = ""
    partial: int = 0


def find_board(grey: np.ndarray, pattern: Pattern) -> Detection:
    """The whole board in a grey frame, by the detectors of the module docstring, in order."""
    found, corners = cv2.findChessboardCorners(grey, pattern.size,
                                               flags=_CLASSIC_FLAGS | cv2.CALIB_CB_FAST_CHECK)
    detector = "classic"
    if not found:
        # The fast check is only a pre-filter: its "no" is asked again in full.
        found, corners = cv2.findChessboardCorners(grey, pattern.size, flags=_CLASSIC_FLAGS)
        detector = "classic, after the fast check refused"
    if not found:
        found, corners = cv2.findChessboardCornersSB(grey, pattern.size, flags=_SB_FLAGS)
        detector = "sector-based"
    if found and corners is not None and len(corners) == pattern.count:
        return Detection(_refine(grey, corners.reshape(-1, 2).astype(np.float32), pattern),
                         detector)
    return Detection(None, "", _partial_corners(grey, pattern))


def _refine(grey: np.ndarray, corners: np.ndarray, pattern: Pattern) -> np.ndarray:
    win = _subpix_half_window(corners, pattern)
    refined = cv2.cornerSubPix(grey, corners.reshape(-1, 1, 2), (win, win), (-1, -1),
                               _SUBPIX_CRITERIA)
    return refined.reshape(-1, 2)


def _partial_corners(grey: np.ndarray, pattern: Pattern) -> int:
    """Inner corners of a board-like grid smaller than the pattern, or 0."""
    ok, corners, meta = cv2.findChessboardCornersSBWithMeta(
        grey, _PARTIAL_PATTERN, cv2.CALIB_CB_LARGER | cv2.CALIB_CB_EXHAUSTIVE)
    if not ok or corners is None or meta is None:
        return 0
    rows, cols = meta.shape
    retval, _ = cv2.estimateChessboardSharpness(grey, (cols, rows), corners)
    width, dark, bright = (float(v) for v in retval[:3])
    if not (width <= 2 * MAX_EDGE_WIDTH_PX and bright - dark >= _PARTIAL_MIN_CONTRAST):
        return 0                                     # texture, not a board
    return min(len(corners), pattern.count - 1)


def detect_corners(grey: np.ndarray, pattern: Pattern) -> np.ndarray | None:
    """All inner corners (N, 2) float32, refined to sub-pixel, or None if not all were found."""
    return find_board(grey, pattern).corners


def _subpix_half_window(corners: np.ndarray, pattern: Pattern) -> int:
    """cornerSubPix's half window: as large as allowed (more pixels, less noise), but well
    inside one square, or the neighbouring corner's edges pull the estimate."""
    grid = corners.reshape(pattern.rows, pattern.cols, 2)
    along = np.linalg.norm(np.diff(grid, axis=1), axis=2).min()
    across = np.linalg.norm(np.diff(grid, axis=0), axis=2).min()
    return int(np.clip(0.4 * min(along, across), 2, 11))


def edge_width_px(grey: np.ndarray, pattern: Pattern, corners: np.ndarray) -> float:
    """The board's mean black-to-white edge width (10 %-90 % rise) in pixels (blur measure)."""
    # estimateChessboardSharpness needs corners in findChessboardCornersSB's format: float32.
    pts = np.ascontiguousarray(corners.reshape(-1, 1, 2), dtype=np.float32)
    retval, _ = cv2.estimateChessboardSharpness(grey, pattern.size, pts)
    width = float(retval[0])
    return width if math.isfinite(width) and width > 0 else math.inf


def corner_shift_px(a: np.ndarray, b: np.ndarray) -> float:
    """Mean corner displacement between two views of the same board, whichever end
    OpenCV started numbering from."""
    forward = np.linalg.norm(a - b, axis=1).mean()
    reverse = np.linalg.norm(a - b[::-1], axis=1).mean()
    return float(min(forward, reverse))


@dataclass
class ViewSelector:
    """Offers frames one by one; keeps sharp, new views of the whole board.

    ``counts`` says what happened to every frame: ``kept``, ``no_board`` (not
    found), ``partial`` (a board only partly in view), ``blurred``, ``duplicate``;
    ``reason`` is the last frame's verdict in words.  Blur is tested before
    novelty so that a blurred copy of a kept view is reported as blurred (the
    reason to fix the capture).
    """
    pattern: Pattern
    max_edge_width_px: float = MAX_EDGE_WIDTH_PX
    min_shift_px: float = MIN_SHIFT_PX
    views: list[View] = field(default_factory=list)
    counts: dict = field(default_factory=lambda: dict(frames=0, kept=0, no_board=0, partial=0,
                                                      blurred=0, duplicate=0))
    reason: str = ""

    def offer(self, grey: np.ndarray, seq: int) -> str:
        """Test one grey frame; returns the verdict (a key of ``counts``)."""
        self.counts["frames"] += 1
        verdict, view, self.reason = self._judge(grey, seq)
        self.counts[verdict] += 1
        if view is not None:
            self.views.append(view)
        return verdict

    def _judge(self, grey, seq) -> tuple[str, View | None, str]:
        p = self.pattern
        found = find_board(grey, p)
        if found.corners is None:
            if found.partial:
                return "partial", None, (f"partial: a board of {found.partial} inner corners is "
                                         f"in view, not the whole {p.cols}x{p.rows}; bring all "
                                         f"of it into the image")
            return "no_board", None, f"not found: no {p.cols}x{p.rows} chessboard"
        corners = found.corners
        width = edge_width_px(grey, p, corners)
        if width > self.max_edge_width_px:
            return "blurred", None, (f"blurred: edge width {width:.2f} px > "
                                     f"{self.max_edge_width_px:g} px (--max-edge-width)")
        for v in self.views:
            shift = corner_shift_px(corners, v.corners)
            if shift < self.min_shift_px:
                return "duplicate", None, (f"near-duplicate of frame {v.seq}: corners moved "
                                           f"{shift:.1f} px < {self.min_shift_px:g} px "
                                           f"(--min-shift)")
        return "kept", View(seq, corners, width), (f"kept ({found.detector} detector, edge "
                                                   f"width {width:.2f} px)")

    def summary(self) -> str:
        c = self.counts
        return (f"{c['frames']} frames: {c['kept']} views kept, {c['blurred']} blurred, "
                f"{c['duplicate']} near-duplicate, {c['no_board'] + c['partial']} without the "
                f"whole board ({c['partial']} partial, {c['no_board']} not found)")


@dataclass(frozen=True)
class Calibration:
    """The fitted camera: matrix K (3.8), distortion ``[k1, k2, p1, p2, k3]`` (3.6)-(3.7)."""
    matrix: np.ndarray
    dist: np.ndarray
    rms_px: float                       # over every corner of the views used
    image_size: tuple[int, int]         # (width, height)
    views_used: tuple[int, ...]         # seq of the views in the fit
    view_rms_px: tuple[float, ...]      # per used view
    outliers: tuple[int, ...] = ()      # seq of views dropped as outliers

    @property
    def fx(self) -> float:
        return float(self.matrix[0, 0])

    @property
    def fy(self) -> float:
        return float(self.matrix[1, 1])

    @property
    def cx(self) -> float:
        return float(self.matrix[0, 2])

    @property
    def cy(self) -> float:
        return float(self.matrix[1, 2])


def _fit(views: list[View], pattern: Pattern, image_size):
    obj = [pattern.object_points()] * len(views)
    img = [v.corners.reshape(-1, 1, 2).astype(np.float32) for v in views]
    # The 5-coefficient model of thesis (3.6)-(3.7): OpenCV's default flags.
    rms, k, d, _r, _t, _si, _se, per_view = cv2.calibrateCameraExtended(
        obj, img, tuple(image_size), None, None, flags=0, criteria=_CALIB_CRITERIA)
    return float(rms), k, d.ravel()[:5], per_view.ravel()


def calibrate(views: list[View], pattern: Pattern, image_size: tuple[int, int], *,
              min_views: int = 10, outlier_factor: float = 3.0,
              outlier_floor_px: float = 1.0) -> Calibration:
    """``cv2.calibrateCamera`` over the views, then once more without outlier views.

    A view whose own RMS error exceeds both ``outlier_factor`` times the median
    and ``outlier_floor_px`` is dropped (a wrongly numbered board, a frame torn
    by the capture) and the fit repeated, provided ``min_views`` remain.
    """
    if len(views) < min_views:
        raise CalibrationError(f"only {len(views)} usable chessboard views, need at least "
                               f"{min_views} (--min-views)")
    rms, k, d, per_view = _fit(views, pattern, image_size)
    limit = max(outlier_factor * float(np.median(per_view)), outlier_floor_px)
    keep = [v for v, e in zip(views, per_view) if e <= limit]
    outliers = tuple(v.seq for v, e in zip(views, per_view) if e > limit)
    if outliers and len(keep) >= min_views:
        views = keep
        rms, k, d, per_view = _fit(views, pattern, image_size)
    else:
        outliers = ()
    if not (np.all(np.isfinite(k)) and np.all(np.isfinite(d)) and math.isfinite(rms)):
        raise CalibrationError("the calibration did not converge (non-finite result); "
                               "capture views with more varied board poses")
    return Calibration(k, d, rms, tuple(image_size), tuple(v.seq for v in views),
                       tuple(float(e) for e in per_view), outliers)


def radial_fold_radius(dist, r_max: float = 3.0) -> float:
    """The smallest undistorted normalised radius at which the radial model (3.6),
    ``r_d = r (1 + k1 r^2 + k2 r^4 + k3 r^6)``, stops increasing (inf if not below
    ``r_max``).  Beyond it two rays land on one pixel: the fit is not to be trusted
    there, and a strong k3 like the thesis's makes this worth checking."""
    k1, k2, _p1, _p2, k3 = (float(x) for x in np.asarray(dist, float).ravel()[:5])
    r = np.linspace(0.0, r_max, 30001)
    slope = 1 + 3 * k1 * r**2 + 5 * k2 * r**4 + 7 * k3 * r**6
    bad = np.nonzero(slope <= 0)[0]
    return float(r[bad[0]]) if len(bad) else math.inf


def distorted_radius(dist, r: float) -> float:
    """``r_d`` of (3.6) for an undistorted normalised radius ``r`` (radial terms only)."""
    k1, k2, _p1, _p2, k3 = (float(x) for x in np.asarray(dist, float).ravel()[:5])
    return r * (1 + k1 * r**2 + k2 * r**4 + k3 * r**6)
