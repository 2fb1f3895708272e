"""Feature points and pyramidal Lucas-Kanade tracking with a forward-backward check (thesis 2.3.1).

Points: a fixed grid of ``n`` points (208 in the thesis, 2.3.4), ``rows x cols`` with the
image's aspect ratio (16 x 13 for 208 at 640 x 480), inset from the border by the LK window.
Every frame pair starts from the same grid in the first frame, so nothing needs re-detecting
and the grid's solid angles are computed once; points on bland patches are dropped by LK's
minimum-eigenvalue test instead.

Tracking: ``cv2.calcOpticalFlowPyrLK`` forward (frame 0 -> 1) from an optional initial guess
(the grid moved by the attitude increment: rotation is known, so LK only has to find the
translational part), then backward (1 -> 0) from the forward result, predicted by the inverse
of the same guess.  A point survives if both
calls report success, it stays inside the image, and it comes back within ``fb_threshold_px``
of where it started (Kalal et al. 2010).

OpenCV's Python binding cannot take the pyramids of ``cv2.buildOpticalFlowPyramid`` as input
(opencv/opencv#4777, open), so each call builds its two pyramids internally; the images
themselves are preprocessed once per frame and the previous one is kept.
"""
from __future__ import annotations

import math

import cv2
import numpy as np


def grid_shape(n_points: int, width_px: int, height_px: int) -> tuple[int, int]:
    """``(rows, cols)`` with ``rows * cols == n_points`` closest to the image aspect, or, if no
    factorisation is within a factor 1.5 of it, the smallest aspect-true grid with at least
    ``n_points`` points."""
    aspect = width_px / height_px
    best = None
    for rows in range(1, n_points + 1):
        if n_points % rows == 0:
            cols = n_points // rows
            score = abs(math.log((cols / rows) / aspect))
            if best is None or score < best[0]:
                best = (score, rows, cols)
    if best[0] <= math.log(1.5):
        return best[1], best[2]
    rows = max(1, round(math.sqrt(n_points / aspect)))
    return rows, math.ceil(n_points / rows)


def make_grid(n_points: int, width_px: int, height_px: int, margin_px: float) -> np.ndarray:
    """Grid points (N, 2) float32, cell centres of a ``rows x cols`` tiling of the inset image."""
    rows, cols = grid_shape(n_points, width_px, height_px)
    x0, x1 = margin_px, width_px - 1 - margin_px
    y0, y1 = margin_px, height_px - 1 - margin_px
    xs = x0 + (np.arange(cols) + 0.5) * (x1 - x0) / cols
    ys = y0 + (np.arange(rows) + 0.5) * (y1 - y0) / rows
    gx, gy = np.meshgrid(xs, ys)
    return np.column_stack([gx.ravel(), gy.ravel()]).astype(np.float32)


def grid_cell_area_px2(n_points: int, width_px: int, height_px: int, margin_px: float) -> float:
    rows, cols = grid_shape(n_points, width_px, height_px)
    return (width_px - 1 - 2 * margin_px) / cols * (height_px - 1 - 2 * margin_px) / rows


class LucasKanade:
    """Forward-backward pyramidal LK with fixed parameters."""

    def __init__(self, window_px: int = 15, levels: int = 3, max_iterations: int = 20,
                 epsilon_px: float = 0.03, min_eigenvalue: float = 1e-3,
                 fb_threshold_px: float = 0.5):
        self.window = (int(window_px), int(window_px))
        self.levels = int(levels)
        self.criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, int(max_iterations),
                         float(epsilon_px))
        self.min_eigenvalue = float(min_eigenvalue)
        self.fb_threshold_px = float(fb_threshold_px)

    def lk(self, img0, img1, pts0, guess=None):
        """One bare ``cv2.calcOpticalFlowPyrLK`` call: ``(pts1 (N,1,2), status (N,1))``."""
        flags = 0
        if guess is not None:
            flags = cv2.OPTFLOW_USE_INITIAL_FLOW
            guess = guess.copy()
        pts1, status, _ = cv2.calcOpticalFlowPyrLK(
            img0, img1, pts0, guess, winSize=self.window, maxLevel=self.levels,
            criteria=self.criteria, flags=flags, minEigThreshold=self.min_eigenvalue)
        return pts1, status

    def track(self, img0: np.ndarray, img1: np.ndarray, pts0: np.ndarray, guess=None):
        """Track ``pts0`` (N, 2) float32 from ``img0`` into ``img1``.

        Returns ``(pts1 (N, 2), ok (N,) bool, fb_error_px (N,))``."""
        p0 = np.ascontiguousarray(pts0, dtype=np.float32).reshape(-1, 1, 2)
        g = None
        if guess is not None:
            g = np.ascontiguousarray(guess, dtype=np.float32).reshape(-1, 1, 2)
        p1, st1 = self.lk(img0, img1, p0, g)
        # Backward from p1 with the inverse prediction (not from p0 itself, which would let a
        # wrong forward match converge back to its start and pass the check).
        gb = None if g is None else (p1 + (p0 - g)).astype(np.float32)
        p0b, st0 = self.lk(img1, img0, p1, gb)
        p1 = p1.reshape(-1, 2)
        fb = np.linalg.norm(p0b.reshape(-1, 2) - p0.reshape(-1, 2), axis=1)
        h, w = img1.shape[:2]
        inside = (p1[:, 0] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= h - 1)
        ok = (st1.ravel() == 1) & (st0.ravel() == 1) & inside & (fb <= self.fb_threshold_px)
        return p1, ok, fb
