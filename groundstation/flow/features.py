"""Where to track: the strongest corner of each grid cell, chosen afresh in every frame.

The thesis tracks a fixed grid of 208 points (2.3.4).  On a real surface most fixed points sit
on nothing trackable: a brick deck is large uniform faces and thin mortar lines, and a point on
a line gives only the motion across it (the aperture problem).  So, as feature trackers
in visual odometry do (Shi & Tomasi 1994, "Good features to track", detected per grid cell so
that the features spread over the view), each cell of the
same ``rows x cols`` tiling keeps the pixel whose structure tensor has the largest *minimum*
eigenvalue.  A corner has two large eigenvalues; a point on an edge or a line has one, and its
minimum eigenvalue is small: cells that hold only lines or a uniform face score low and are
dropped (``min_relative`` of a high quantile of the cell scores), so the aperture problem is
handled by not tracking such points at all, while every cell that holds a corner contributes
one, spread over the view (the spread keeps the least squares of ``w`` well conditioned).

Cost: the minimum-eigenvalue map (``cv2.cornerMinEigenVal``) is computed on the image halved by
``cv2.pyrDown`` (a quarter of the pixels; the LK window is 15 px, so a 5 x 5 block at half
resolution is 10 x 10 px, the scale LK tracks at), and the per-cell arg-max is one reshape: no
Python loop over cells.  The candidates are half-resolution pixel centres, i.e. full-resolution
pixels ``(2 j, 2 i)`` (``pyrDown`` centres its output pixel ``j`` on input pixel ``2 j``), so
their body rays and solid angles are a table computed once per camera.
"""
from __future__ import annotations

import cv2
import numpy as np

from .tracking import grid_shape


class CellCorners:
    """Per-cell strongest corners of a frame (module docstring)."""

    def __init__(self, n_points: int, width_px: int, height_px: int, margin_px: float,
                 block_px: int = 5, min_relative: float = 0.05, quantile: float = 0.9):
        self.rows, self.cols = grid_shape(n_points, width_px, height_px)
        self.block = int(block_px)
        self.min_relative = float(min_relative)
        self.quantile = float(quantile)
        hw, hh = (width_px + 1) // 2, (height_px + 1) // 2        # pyrDown's output size
        # Half-resolution pixels whose full-resolution position (2 j, 2 i) is inside the inset.
        j0 = int(np.ceil(margin_px / 2.0))
        j1 = int(np.floor((width_px - 1 - margin_px) / 2.0))
        i0 = int(np.ceil(margin_px / 2.0))
        i1 = int(np.floor((height_px - 1 - margin_px) / 2.0))
        self.cw = (j1 - j0 + 1) // self.cols
        self.ch = (i1 - i0 + 1) // self.rows
        if self.cw < 1 or self.ch < 1:
            raise ValueError(f"{n_points} cells do not fit a {width_px}x{height_px} image")
        # Centre the whole cells in the inset (the remainder split between the two sides).
        self.j0 = j0 + ((j1 - j0 + 1) - self.cols * self.cw) // 2
        self.i0 = i0 + ((i1 - i0 + 1) - self.rows * self.ch) // 2
        self.half_shape = (hh, hw)
        cell_i, cell_j = np.mgrid[0:self.ch, 0:self.cw]
        self._offsets = np.column_stack([cell_j.ravel(), cell_i.ravel()])   # (ch*cw, 2)
        cr, cc = np.mgrid[0:self.rows, 0:self.cols]
        self._cell_origin = np.column_stack([self.j0 + cc.ravel() * self.cw,
                                             self.i0 + cr.ravel() * self.ch])  # (cells, 2)

    @property
    def n_cells(self) -> int:
        return self.rows * self.cols

    def strength_map(self, image: np.ndarray) -> np.ndarray:
        """The minimum eigenvalue of the structure tensor at half resolution (float32)."""
        small = cv2.pyrDown(image)
        return cv2.cornerMinEigenVal(small, self.block, ksize=3)

    def detect(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(points_px (K, 2) float32 full resolution, cell (K,) int, strength (K,))`` for
        the cells whose best corner is strong enough, in cell order."""
        eig = self.strength_map(image)
        region = eig[self.i0:self.i0 + self.rows * self.ch, self.j0:self.j0 + self.cols * self.cw]
        blocks = region.reshape(self.rows, self.ch, self.cols, self.cw).transpose(0, 2, 1, 3)
        blocks = blocks.reshape(self.n_cells, self.ch * self.cw)
        best = blocks.argmax(axis=1)
        score = blocks[np.arange(self.n_cells), best]
        # np.quantile's 'linear' method, by one partition (np.quantile costs ~0.1 ms here).
        pos = self.quantile * (len(score) - 1)
        lo = int(pos)
        part = np.partition(score, (lo, min(lo + 1, len(score) - 1)))
        q = part[lo] + (pos - lo) * (part[min(lo + 1, len(score) - 1)] - part[lo])
        floor = self.min_relative * float(q)
        keep = np.flatnonzero(score > max(floor, 0.0))
        half = self._cell_origin[keep] + self._offsets[best[keep]]
        return (2.0 * half).astype(np.float32), keep, score[keep]
