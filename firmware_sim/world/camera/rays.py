"""The lens, fixed per camera: each output pixel's ray, and the tables the kernels walk.

Each output pixel's ray is stored as its point on an undistorted *canvas* with the same
focal length (``K'``: ``K`` with a shifted principal point), found once by Newton's method
on OpenCV's distortion model (to 1e-9, :func:`undistort_normalized`) and kept as int16
offsets from the pixel (1/512 px at the default intrinsics): the lens is exact per (3.9).
:class:`PixelRays` also cuts the output rows into the kernels' segments of ``SEG`` pixels.
"""
from __future__ import annotations

import math

import numpy as np

from flightmath.camera import CameraParams

from .kernels import SEG

HORIZON_EPS = 1e-3       # rays with a down component below this miss the planes


def distort_normalized(x, y, dist):
    """OpenCV's distortion of normalized coordinates (3.6)-(3.7)."""
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


def undistort_normalized(xd, yd, dist, iterations: int = 30):
    """Invert :func:`distort_normalized` by Newton's method (vectorised).

    Worked in blocks of ``_NEWTON_BLOCK`` points (the temporaries of a 640x480 image at
    once would be ~60 MB), every block taking the same steps: each iteration updates
    every point, and the iterations stop when the largest residual over all points was
    below 1e-12, as for the whole array at once (the result is the same to the bit).
    """
    k1, k2, p1, p2, k3 = dist
    xd, yd = np.broadcast_arrays(np.asarray(xd, dtype=float), np.asarray(yd, dtype=float))
    shape = xd.shape
    xd, yd = xd.reshape(-1), yd.reshape(-1)
    x, y = xd.copy(), yd.copy()
    blocks = [slice(i, i + _NEWTON_BLOCK) for i in range(0, x.size, _NEWTON_BLOCK)]
    for _ in range(iterations):
        worst = []
        for b in blocks:
            xb, yb, xdb, ydb = x[b], y[b], xd[b], yd[b]
            r2 = xb * xb + yb * yb
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            d_radial = k1 + r2 * (2 * k2 + 3 * k3 * r2)          # d radial / d r2
            fx, fy = distort_normalized(xb, yb, dist)
            ex, ey = fx - xdb, fy - ydb
            j11 = radial + 2 * xb * xb * d_radial + 2 * p1 * yb + 6 * p2 * xb
            j12 = 2 * xb * yb * d_radial + 2 * p1 * xb + 2 * p2 * yb
            j21 = 2 * xb * yb * d_radial + 2 * p1 * xb + 2 * p2 * yb
            j22 = radial + 2 * yb * yb * d_radial + 6 * p1 * yb + 2 * p2 * xb
            det = j11 * j22 - j12 * j21
            nx = xb - (j22 * ex - j12 * ey) / det
            ny = yb - (j11 * ey - j21 * ex) / det
            x[b], y[b] = nx, ny
            worst += [np.abs(ex).max(), np.abs(ey).max()]
        if np.max(worst) < 1e-12:           # np.max: a NaN residual never stops it
            break
    worst = []
    for b in blocks:
        fx, fy = distort_normalized(x[b], y[b], dist)
        worst += [np.abs(fx - xd[b]).max(), np.abs(fy - yd[b]).max()]
    worst = float(np.max(worst))
    if not worst < 1e-9:
        raise ValueError(f"the distortion model cannot be inverted over the image "
                         f"(residual {worst:.3g}); is it monotonic out to the corners?")
    return x.reshape(shape), y.reshape(shape)


_NEWTON_BLOCK = 1 << 15


class PixelRays:
    """Per camera, fixed: the canvas (``canvas_size``, ``k_canvas`` and its inverse), each
    output pixel's canvas point ``(column, row) + (dx, dy) * inv`` (int16 offsets ``dx``,
    ``dy``; ``w64`` the image width for the kernels), the canvas box around those points
    (``canvas_box``, with ``box_eps`` for the horizon test at its corners), and the segments
    (see :mod:`.kernels`): ``seg_start``, ``seg_len``, the canvas point of each one's middle
    pixel ``(seg_u, seg_v)`` and radius ``seg_r``, and the canvas points ``shadow_u``,
    ``shadow_v`` of its pixels 0, 8, 16, 24 and last (for :func:`.kernels.shadow_touch`)."""

    def __init__(self, cam: CameraParams):
        w, h = cam.width_px, cam.height_px
        u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        xn, yn = undistort_normalized((u - cam.cx_px) / cam.fx_px, (v - cam.cy_px) / cam.fy_px,
                                      cam.dist)
        uu, vv = cam.fx_px * xn + cam.cx_px, cam.fy_px * yn + cam.cy_px
        ox, oy = math.floor(uu.min()) - 2, math.floor(vv.min()) - 2
        self.canvas_size = (math.ceil(uu.max()) - ox + 3, math.ceil(vv.max()) - oy + 3)
        self.k_canvas = np.array([[cam.fx_px, 0.0, cam.cx_px - ox],
                                  [0.0, cam.fy_px, cam.cy_px - oy], [0.0, 0.0, 1.0]])
        self.k_canvas_inv = np.linalg.inv(self.k_canvas)
        # Each output pixel's canvas coordinates (where its ray meets the canvas plane) as
        # (column, row) + (dx, dy) / scale, the offsets in int16: half the memory traffic of
        # float32 coordinates, and finer than the 1/32 px of OpenCV's fixed-point maps.
        du, dv = uu - ox - np.arange(w), vv - oy - np.arange(h)[:, None]
        big = max(float(np.abs(du).max()), float(np.abs(dv).max()), 1.0)
        scale = 2.0 ** min(math.floor(math.log2(32000.0 / big)), 12)
        if scale < 32:
            raise ValueError(f"the distortion moves pixels by up to {big:.0f} px: too strong "
                             "for the renderer's int16 offset tables")
        self.dx = np.round(du * scale).astype(np.int16).reshape(-1)
        self.dy = np.round(dv * scale).astype(np.int16).reshape(-1)
        self.inv = np.float32(1.0 / scale)
        self.w64 = np.uint64(w)
        x0, x1 = float(uu.min() - ox) - 0.01, float(uu.max() - ox) + 0.01
        y0, y1 = float(vv.min() - oy) - 0.01, float(vv.max() - oy) + 0.01
        self.canvas_box = np.array([[x0, x1, x1, x0], [y0, y0, y1, y1], [1.0, 1.0, 1.0, 1.0]])
        self.box_eps = 2 * HORIZON_EPS * np.linalg.norm(self.k_canvas_inv @ self.canvas_box, axis=0)
        uu = (np.arange(w, dtype=np.float32) + self.dx.reshape(h, w) * self.inv).astype(float) + ox
        vv = (np.arange(h, dtype=np.float32)[:, None] + self.dy.reshape(h, w) * self.inv).astype(float) + oy
        # Segments of SEG pixels along each row (see the kernels): first pixel, length, the
        # canvas point of the middle pixel and the radius of the segment's canvas points.
        starts, lens, su, sv, sr = [], [], [], [], []
        for x0 in range(0, w, SEG):
            x1 = min(x0 + SEG, w)
            mid = (x0 + x1 - 1) // 2
            cu, cv = uu[:, mid:mid + 1] - ox, vv[:, mid:mid + 1] - oy
            radius = np.hypot(uu[:, x0:x1] - ox - cu, vv[:, x0:x1] - oy - cv).max(axis=1)
            starts.append(np.arange(h) * w + x0)
            lens.append(np.full(h, x1 - x0))
            su.append(cu[:, 0])
            sv.append(cv[:, 0])
            sr.append(radius * (1 + 1e-6) + 0.5 + 1e-3)   # + half a pixel; float32: a margin
        order = np.argsort(np.concatenate(starts), kind="stable")
        self.seg_start = np.concatenate(starts)[order].astype(np.uint64)   # unsigned: no wraparound
        self.seg_len = np.concatenate(lens)[order].astype(np.uint64)
        self.seg_u = np.concatenate(su)[order]
        self.seg_v = np.concatenate(sv)[order]
        self.seg_r = np.concatenate(sr)[order]
        # Pixels 0, 8, 16, 24 and the last of each segment, for shadow_touch.
        start, length = self.seg_start.astype(np.int64), self.seg_len.astype(np.int64)
        offsets = np.minimum(np.array([0, 8, 16, 24, SEG - 1])[:, None], length - 1)
        idx = start + offsets
        self.shadow_u = np.ascontiguousarray((uu - ox).reshape(-1)[idx], dtype=np.float32)
        self.shadow_v = np.ascontiguousarray((vv - oy).reshape(-1)[idx], dtype=np.float32)

    @property
    def n_segments(self) -> int:
        return len(self.seg_start)
