"""The downward camera: what it sees of the floor and the landing platform.

Model.  A pinhole with the thesis intrinsics and OpenCV ``[k1, k2, p1, p2, k3]``
distortion (:class:`flightmath.camera.CameraParams`), mounted by
``r_body_from_camera`` (camera frame: x right, y down, z optical axis; the
default puts the image top toward the nose), at the vehicle's centre of mass.
A world point ``X`` (NED) is at ``X_c = R_cn (X - p)`` in the camera frame,
with ``R_cn = (R(q) R_bc)^T``, and at undistorted pixel ``~ K X_c``.

Scene.  The floor is the plane ``z = 0`` (NED) with a tiled texture; the deck
is the square ``|n - c_n|, |e - c_e| <= half`` on the plane ``z = -h(t)``
(:class:`firmware_sim.world.platform.Platform`), with its own texture
stretched over it; the box sides below the deck are one flat grey
(``side_grey``), drawn only where the camera can see them (from outside the
footprint).  Texture layout: as seen from above with north up (row index
southward, column index eastward); the floor tile is centred on the NED
origin and repeats; one texel is ``texel_m`` metres (see ``textures.py``).

How a frame is made (1.5-2.2 ms at 640x480 on one core; see the benchmark):

1. Each plane's image under a pinhole is a projective warp of its texture:
   texel ``(c, r, 1)`` maps to the plane point ``X - p = B (c, r, 1)`` with
   ``B = [[0, -s, n0 - p_n], [s, 0, e0 - p_e], [0, 0, z0 - p_d]]``, hence to
   the undistorted pixel ``~ K' R_cn B (c, r, 1)``: the homography
   ``H = K' R_cn B``.  ``cv2.warpPerspective`` (inverse map, INTER_LINEAR)
   draws the planes on an undistorted *canvas* with the same focal length,
   large enough to hold every ray of the distorted image (``K'`` is ``K``
   with a shifted principal point).  The floor texture is stored as 2x2
   tiles and shifted by whole tiles so the view never needs wrapping, and
   the deck texture has a wide replicated border: OpenCV's warp is several
   times slower for pixels that sample outside its source.
2. The deck top is a convex polygon on the canvas (its corners projected,
   clipped at the near plane ``z_c >= 1 cm``).  Warps run in bands of rows:
   the floor only outside the polygon's interior span, the deck only inside
   its outer span.  The deck is composited with an anti-aliased coverage
   computed from the polygon's edge lines (``_composite``: per row, a copy
   of the interior and a blend of the few edge pixels), so its edge sits at
   the true edge to a fraction of a pixel.
3. Rays that miss the planes (beyond the horizon: no downward component)
   are painted ``background_grey``.
4. One precomputed ``cv2.remap`` applies the lens distortion: for each
   distorted output pixel, the canvas pixel its ray comes from (found once by
   Newton's method on OpenCV's distortion model, to 1e-9).

Anti-aliasing: each texture is a mip pyramid; each plane uses the level
whose texel best matches the pixel footprint (distance along the optical
axis / f) at the image centre, ``round(log2(footprint / texel) + mip_bias)``.

Realism (:class:`EffectsParams`, all drawn from the ``numpy.random.Generator``
passed in, so a run repeats from its seed): a moving soft shadow (an ellipse
fixed in NED, moving at constant velocity, darkening by ``shadow_depth``;
part of :meth:`Camera.render`), and in :meth:`Camera.expose` / ``capture``:
motion blur (mean of ``blur_samples`` sub-frame renders across
``exposure_s``, the poses extrapolated back from the end of exposure with
the true velocity and body rate), brightness and contrast drift
(Ornstein-Uhlenbeck walks with stationary std ``drift_*`` and time constant
``drift_tau_s``: ``out = g (in - 128) + 128 + b``), sensor noise (Gaussian,
``noise_sigma_grey``; drawn as 256-level quantised Gaussian from random
bytes, truncated at 2.9 sigma and scaled to the exact std, because a float
normal per pixel would cost 3 ms), and dropped frames (``drop_prob``; the
frame is not returned but its ``seq`` is used, so the receiver sees a gap).
A frame's ``t_capture_s`` is the middle of its exposure, in sim time.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from flightmath._jit import njit
from flightmath.camera import CameraParams
from flightmath.params import load, spec
from flightmath.quaternion import integrate, to_matrix

from . import textures

NEAR_M = 0.01            # near clipping plane for the box geometry
HORIZON_EPS = 1e-3       # rays with a down component below this miss the planes
FLOOR_SPAN_M = 8.0       # the floor tile is repeated to span at least this
BAND_PX = 64


@dataclass(frozen=True)
class FloorParams:
    texture: str = spec("procedural", doc='"procedural" or an image file, tiled over the floor')
    texel_m: float = spec(0.004, gt=1e-5, le=1.0, unit="m", doc="metres per texel")
    size_px: int = spec(2048, ge=64, le=8192, unit="px", doc="procedural tile side")
    seed: int = spec(0, ge=0, doc="procedural")
    feature_min_m: float = spec(0.02, gt=0.0, le=100.0, unit="m", doc="shortest wavelength")
    feature_max_m: float = spec(0.5, gt=0.0, le=100.0, unit="m", doc="longest wavelength")


@dataclass(frozen=True)
class DeckParams:
    texture: str = spec("procedural", doc='"procedural" or an image file, stretched over the deck')
    texel_m: float = spec(0.002, gt=1e-5, le=1.0, unit="m", doc="procedural: metres per texel")
    seed: int = spec(1, ge=0, doc="procedural")
    feature_min_m: float = spec(0.03, gt=0.0, le=100.0, unit="m", doc="shortest wavelength")
    feature_max_m: float = spec(0.25, gt=0.0, le=100.0, unit="m", doc="longest wavelength")
    side_grey: int = spec(90, ge=0, le=255, doc="the box sides below the deck")


@dataclass(frozen=True)
class EffectsParams:
    noise_sigma_grey: float = spec(0.0, ge=0.0, le=100.0, doc="sensor noise std, grey levels")
    drift_gain_sigma: float = spec(0.0, ge=0.0, le=1.0, doc="contrast gain std about 1")
    drift_offset_sigma_grey: float = spec(0.0, ge=0.0, le=128.0, doc="brightness offset std")
    drift_tau_s: float = spec(10.0, gt=0.0, le=1e4, unit="s", doc="drift time constant")
    shadow_depth: float = spec(0.0, ge=0.0, le=1.0, doc="0: no shadow; 1: black")
    shadow_semi_axes_m: tuple[float, ...] = spec((1.5, 0.4), length=2, gt=0.0, le=1e3, unit="m",
                                                 doc="north, east semi-axes of the ellipse")
    shadow_softness_m: float = spec(0.3, gt=0.0, le=100.0, unit="m", doc="width of the penumbra")
    shadow_start_ned_m: tuple[float, ...] = spec((0.0, -3.0), length=2, ge=-1e4, le=1e4, unit="m",
                                                 doc="centre (north, east) at t = 0")
    shadow_velocity_ned_m_s: tuple[float, ...] = spec((0.0, 0.3), length=2, ge=-100.0, le=100.0,
                                                      unit="m/s")
    exposure_s: float = spec(0.0, ge=0.0, le=0.2, unit="s", doc="0: no motion blur")
    blur_samples: int = spec(4, ge=1, le=32, doc="sub-frame renders across the exposure")
    drop_prob: float = spec(0.0, ge=0.0, le=1.0, doc="probability a frame is lost")


@dataclass(frozen=True)
class SceneParams:
    floor: FloorParams = FloorParams()
    platform: DeckParams = DeckParams()
    effects: EffectsParams = EffectsParams()
    background_grey: int = spec(128, ge=0, le=255, doc="where no plane is seen")
    mip_levels: int = spec(6, ge=1, le=12, doc="pyramid levels per texture")
    mip_bias: float = spec(0.0, ge=-4.0, le=4.0, doc="+1: one level blurrier")


def load_scene(path: str | Path) -> SceneParams:
    """Read a scene TOML; texture paths are taken relative to the file's folder."""
    scene = load(path, SceneParams)
    base = Path(path).parent

    def fix(sub):
        if sub.texture == "procedural" or Path(sub.texture).is_absolute():
            return sub
        return dataclasses.replace(sub, texture=str(base / sub.texture))
    return dataclasses.replace(scene, floor=fix(scene.floor), platform=fix(scene.platform))


@dataclass(frozen=True)
class Frame:
    image: np.ndarray        # (height, width) uint8
    t_capture_s: float       # sim time, middle of the exposure
    seq: int                 # capture index; a dropped frame leaves a gap


def distort_normalized(x, y, dist):
    """OpenCV's distortion of normalized coordinates (3.6)-(3.7)."""
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


def undistort_normalized(xd, yd, dist, iterations: int = 30):
    """Invert :func:`distort_normalized` by Newton's method (vectorised)."""
    k1, k2, p1, p2, k3 = dist
    x, y = np.array(xd, dtype=float), np.array(yd, dtype=float)
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        d_radial = k1 + r2 * (2 * k2 + 3 * k3 * r2)          # d radial / d r2
        fx, fy = distort_normalized(x, y, dist)
        ex, ey = fx - xd, fy - yd
        j11 = radial + 2 * x * x * d_radial + 2 * p1 * y + 6 * p2 * x
        j12 = 2 * x * y * d_radial + 2 * p1 * x + 2 * p2 * y
        j21 = 2 * x * y * d_radial + 2 * p1 * x + 2 * p2 * y
        j22 = radial + 2 * y * y * d_radial + 6 * p1 * y + 2 * p2 * x
        det = j11 * j22 - j12 * j21
        x = x - (j22 * ex - j12 * ey) / det
        y = y - (j11 * ey - j21 * ex) / det
        if max(np.abs(ex).max(), np.abs(ey).max()) < 1e-12:
            break
    fx, fy = distort_normalized(x, y, dist)
    worst = max(np.abs(fx - xd).max(), np.abs(fy - yd).max())
    if not worst < 1e-9:
        raise ValueError(f"the distortion model cannot be inverted over the image "
                         f"(residual {worst:.3g}); is it monotonic out to the corners?")
    return x, y


def _clip_polygon(points: np.ndarray, g) -> np.ndarray:
    """Sutherland-Hodgman: the part of a convex polygon where ``g(point) >= 0``."""
    out = []
    n = len(points)
    vals = [g(p) for p in points]
    for i in range(n):
        a, b, ga, gb = points[i], points[(i + 1) % n], vals[i], vals[(i + 1) % n]
        if ga >= 0:
            out.append(a)
        if (ga >= 0) != (gb >= 0):
            out.append(a + (b - a) * (ga / (ga - gb)))
    return np.array(out).reshape(-1, points.shape[1])


def _fixed(points_px: np.ndarray) -> np.ndarray:
    """Polygon vertices in cv2's 4-bit fixed point (``shift=4``)."""
    return np.round(np.asarray(points_px) * 16.0).astype(np.int32).reshape(-1, 1, 2)


def _translate(dx, dy):
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


@njit(cache=True)
def _composite(dst, src, lines):
    """Blend ``src`` over ``dst`` inside a convex polygon, anti-aliased.

    ``lines[i] = (a, b, c)`` with ``a**2 + b**2 = 1``: the signed distance in
    pixels of pixel (u, v) from edge i, positive inside, is ``a u + b v + c``.
    A pixel's coverage is ``prod_i clip(0.5 + d_i, 0, 1)`` (exact for an edge
    along a pixel row or column, within ~0.1 otherwise).  Per row, the pixels
    at least half a pixel inside every edge form one interval, copied outright;
    only the few pixels on either side of it are blended.
    """
    rows, cols = src.shape
    n = lines.shape[0]
    for v in range(rows):
        lo_full, hi_full, lo_any, hi_any = 0.0, cols - 1.0, 0.0, cols - 1.0
        for i in range(n):
            a, k = lines[i, 0], lines[i, 1] * v + lines[i, 2]
            if abs(a) < 1e-12:
                if k <= -0.5:
                    lo_any, hi_any = 1.0, 0.0
                if k < 0.5:
                    lo_full, hi_full = 1.0, 0.0
                continue
            full, touch = (0.5 - k) / a, (-0.5 - k) / a      # where d_i = 0.5 and d_i = -0.5
            if a > 0:
                lo_full, lo_any = max(lo_full, full), max(lo_any, touch)
            else:
                hi_full, hi_any = min(hi_full, full), min(hi_any, touch)
        u0, u1 = max(int(math.floor(lo_any)), 0), min(int(math.ceil(hi_any)), cols - 1)
        f0, f1 = int(math.ceil(lo_full)), int(math.floor(hi_full))
        if f0 > f1:
            f0, f1 = u1 + 1, u1
        row_d, row_s = dst[v], src[v]
        row_d[f0:f1 + 1] = row_s[f0:f1 + 1]
        for u in range(u0, min(f0, u1 + 1)):
            _blend_pixel(row_d, row_s, lines, v, u)
        for u in range(max(f1 + 1, u0), u1 + 1):
            _blend_pixel(row_d, row_s, lines, v, u)


@njit(cache=True, inline="always")
def _blend_pixel(row_d, row_s, lines, v, u):
    cover = 1.0
    for i in range(lines.shape[0]):
        d = lines[i, 0] * u + lines[i, 1] * v + lines[i, 2]
        cover *= min(max(0.5 + d, 0.0), 1.0)
    if cover > 0.0:
        row_d[u] = np.uint8(row_d[u] * (1.0 - cover) + row_s[u] * cover + 0.5)


def _edge_lines(poly_px: np.ndarray) -> np.ndarray:
    """Unit-normal edge lines of a convex polygon, positive inside."""
    pts = np.asarray(poly_px, dtype=float)
    centre = pts.mean(axis=0)
    out = []
    for i in range(len(pts)):
        p0, p1 = pts[i], pts[(i + 1) % len(pts)]
        d = p1 - p0
        length = math.hypot(d[0], d[1])
        if length < 1e-9:
            continue
        a, b = -d[1] / length, d[0] / length
        c = -(a * p0[0] + b * p0[1])
        if a * centre[0] + b * centre[1] + c < 0:
            a, b, c = -a, -b, -c
        out.append((a, b, c))
    return np.array(out, dtype=float).reshape(-1, 3)


def _warp_into(dst, tex, m, x0, y0, x1, y1, border=cv2.BORDER_REPLICATE):
    """``dst[y0:y1, x0:x1]`` = the texture through canvas -> texel map ``m`` (in place)."""
    cv2.warpPerspective(tex, m @ _translate(x0, y0), (x1 - x0, y1 - y0), dst=dst[y0:y1, x0:x1],
                        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=border)


def _row_span(poly, y):
    """Where the row ``y`` crosses a convex polygon: (x_left, x_right) or None."""
    xs = []
    n = len(poly)
    for i in range(n):
        (xa, ya), (xb, yb) = poly[i], poly[(i + 1) % n]
        if (ya <= y <= yb or yb <= y <= ya) and ya != yb:
            xs.append(xa + (xb - xa) * (y - ya) / (yb - ya))
    return (min(xs), max(xs)) if xs else None


def _band_spans(poly, h, w, band):
    """Per band of rows ``[y0, y1)``: the deck's outer x-span and the interior x-span.

    The outer span holds every pixel the deck can touch (to 2 px); the interior
    span only pixels at least 1.5 px inside it (the left edge of a convex
    polygon is convex in y, so its maximum over a band is at an end row).
    """
    if poly is None:
        return [(0, h, 0, 0, 0, 0)]
    out = []
    for y0 in range(0, h, band):
        y1 = min(y0 + band, h)
        top, bottom = y0 - 2.0, y1 + 1.0
        ends = [_row_span(poly, top), _row_span(poly, bottom)]
        xs = [x for e in ends if e is not None for x in e]
        xs += [x for x, y in poly if top <= y <= bottom]
        if not xs:
            out.append((y0, y1, 0, 0, 0, 0))
            continue
        lo, hi = max(int(math.floor(min(xs))) - 2, 0), min(int(math.ceil(max(xs))) + 3, w)
        in_lo = in_hi = 0
        if ends[0] is not None and ends[1] is not None:
            a = max(int(math.ceil(max(ends[0][0], ends[1][0]) + 1.5)), 0)
            b = min(int(math.floor(min(ends[0][1], ends[1][1]) - 1.5)) + 1, w)
            if b > a:
                in_lo, in_hi = a, b
        out.append((y0, y1, lo, hi, in_lo, in_hi))
    return out


class _Surface:
    """A texture pyramid, its texel size, and its layout (tile size, repeats, border)."""

    def __init__(self, levels, texel_n_m, texel_e_m, tile_px=(0, 0), repeats=1, pad_px=0):
        self.levels, self.texel_n_m, self.texel_e_m = levels, texel_n_m, texel_e_m
        self.tile_px, self.repeats, self.pad_px = tile_px, repeats, pad_px

    def level_for(self, distance_m, focal_px, bias):
        footprint = distance_m / focal_px
        k = math.floor(math.log2(max(footprint, 1e-12) / min(self.texel_n_m, self.texel_e_m))
                       + 0.5 + bias)
        return min(max(k, 0), len(self.levels) - 1)


class Camera:
    """Renders the downward camera's view from the true pose."""

    def __init__(self, camera: CameraParams, scene: SceneParams = SceneParams(),
                 rng: np.random.Generator | None = None):
        self.camera, self.scene = camera, scene
        self.rng = np.random.default_rng(0) if rng is None else rng
        self._r_bc = np.asarray(camera.r_body_from_camera, dtype=float)
        self._build_distortion_map()
        self._floor = self._build_floor(scene.floor)
        self._decks: dict[float, _Surface] = {}
        self._noise_lut = self._gaussian_lut(scene.effects.noise_sigma_grey)
        self._drift = np.zeros(2)          # contrast gain - 1, brightness offset
        self._t_last: float | None = None
        self.seq = 0
        self.counters = {"captured": 0, "dropped": 0}

    # ---- construction -----------------------------------------------------------------
    def _build_distortion_map(self):
        cam = self.camera
        w, h = cam.width_px, cam.height_px
        u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        xn, yn = undistort_normalized((u - cam.cx_px) / cam.fx_px, (v - cam.cy_px) / cam.fy_px,
                                      cam.dist)
        uu, vv = cam.fx_px * xn + cam.cx_px, cam.fy_px * yn + cam.cy_px
        ox, oy = math.floor(uu.min()) - 2, math.floor(vv.min()) - 2
        self.canvas_size = (math.ceil(uu.max()) - ox + 3, math.ceil(vv.max()) - oy + 3)
        self.k_canvas = np.array([[cam.fx_px, 0.0, cam.cx_px - ox],
                                  [0.0, cam.fy_px, cam.cy_px - oy], [0.0, 0.0, 1.0]])
        self._k_canvas_inv = np.linalg.inv(self.k_canvas)
        self._map1, self._map2 = cv2.convertMaps((uu - ox).astype(np.float32),
                                                 (vv - oy).astype(np.float32), cv2.CV_16SC2)
        # Rays of a coarse grid (for the shadow), in the camera frame.
        gw, gh = math.ceil(w / 8), math.ceil(h / 8)
        gu = (np.arange(gw) + 0.5) * (w / gw) - 0.5
        gv = (np.arange(gh) + 0.5) * (h / gh) - 0.5
        gx, gy = np.meshgrid((gu - cam.cx_px) / cam.fx_px, (gv - cam.cy_px) / cam.fy_px)
        gx, gy = undistort_normalized(gx, gy, cam.dist)
        self._grid_rays = np.stack([gx, gy, np.ones_like(gx)], -1).reshape(-1, 3)
        self._grid_shape = (gh, gw)

    def _build_floor(self, p: FloorParams) -> _Surface:
        if p.texture == "procedural":
            tile = textures.procedural_floor(p.seed, p.size_px, p.texel_m, p.feature_min_m,
                                             p.feature_max_m)
        else:
            tile = textures.load_image(p.texture)
        # Repeat the tile (at least 2x2, at least ~8 m, at most 4096 texels a side) so the
        # view, centred by whole-tile shifts, rarely needs OpenCV's (slow) wrapping border.
        tile_m = max(tile.shape) * p.texel_m
        reps = max(2, min(math.ceil(FLOOR_SPAN_M / tile_m), 4096 // max(tile.shape)))
        levels = textures.mip_pyramid(np.tile(tile, (reps, reps)), self.scene.mip_levels,
                                      periodic=True)
        return _Surface(levels, p.texel_m, p.texel_m, tile.shape, reps)

    def _deck(self, half_m: float) -> _Surface:
        surf = self._decks.get(half_m)
        if surf is not None:
            return surf
        p, size_m = self.scene.platform, 2.0 * half_m
        if p.texture == "procedural":
            n = max(16, int(round(size_m / p.texel_m)))
            img = textures.procedural_deck(p.seed, n, p.feature_min_m, p.feature_max_m, size_m)
        else:
            img = textures.load_image(p.texture)
        rows, cols = img.shape
        # A wide replicated border: OpenCV's warp is several times slower for pixels that
        # sample outside its source, and the deck's bounding box reaches ~40 % beyond it.
        pad = max(rows, cols) // 2 + 2
        padded = cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
        levels = textures.mip_pyramid(padded, self.scene.mip_levels, periodic=False)
        surf = _Surface(levels, size_m / rows, size_m / cols, pad_px=pad)
        self._decks[half_m] = surf
        return surf

    @staticmethod
    def _gaussian_lut(sigma: float) -> np.ndarray:
        from statistics import NormalDist
        q = np.array([NormalDist().inv_cdf((i + 0.5) / 256) for i in range(256)])
        return (q * (sigma / q.std())).astype(np.float32).reshape(1, 256)

    # ---- geometry ---------------------------------------------------------------------
    def r_camera_from_ned(self, q_body_to_ned) -> np.ndarray:
        return (to_matrix(np.asarray(q_body_to_ned, dtype=float)) @ self._r_bc).T

    def _homography(self, r_cn, p, z0, n0, e0, s_n, s_e, scale):
        """Level texel (c, r) -> canvas pixel, for the plane z = z0 (module docstring)."""
        b = np.array([[0.0, -s_n * scale, n0 - p[0]], [s_e * scale, 0.0, e0 - p[1]],
                      [0.0, 0.0, z0 - p[2]]])
        return self.k_canvas @ r_cn @ b

    def _horizon_polygon(self, r_cn):
        """Canvas polygon whose rays miss every horizontal plane below the camera, or None."""
        line = r_cn[:, 2] @ self._k_canvas_inv          # down component of the ray (u, v, 1)
        w, h = self.canvas_size
        rect = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]]) - 0.5
        def g(pt):
            return HORIZON_EPS - (line[0] * pt[0] + line[1] * pt[1] + line[2]) / np.linalg.norm(
                self._k_canvas_inv @ np.array([pt[0], pt[1], 1.0]))
        if all(g(c) < 0 for c in rect):
            return None
        poly = _clip_polygon(rect, g)
        return poly if len(poly) >= 3 else None

    def _project(self, pts_cam):
        return (pts_cam @ self.k_canvas.T)[:, :2] / pts_cam[:, 2:3]

    # ---- rendering --------------------------------------------------------------------
    def _canvas(self, p, q, t_s, platform) -> np.ndarray:
        p = np.asarray(p, dtype=float)
        r_cn = self.r_camera_from_ned(q)
        w, h = self.canvas_size
        canvas = np.empty((h, w), np.uint8)
        if p[2] >= -1e-6:                                 # at or below the floor
            canvas[...] = self.scene.background_grey
            return canvas
        deck = None
        if platform is not None:
            c_n, c_e = (float(v) for v in platform.centre_ned_m(t_s))
            deck = (float(platform.height_m(t_s)), c_n, c_e, float(platform.params.half_size_m))
        poly = self._deck_polygon(r_cn, p, deck) if deck is not None else None
        # Bands of rows: the floor is warped only outside the deck's interior span, the
        # deck only inside its outer span (both to a 1-2 px margin for the anti-aliased edge).
        spans = _band_spans(poly, h, w, BAND_PX)
        floor_tex, floor_m, border = self._floor_warp(r_cn, p)
        for y0, y1, lo, hi, in_lo, in_hi in spans:
            for x0, x1 in ((0, in_lo), (in_hi, w)) if in_lo < in_hi else ((0, w),):
                if x1 > x0:
                    _warp_into(canvas, floor_tex, floor_m, x0, y0, x1, y1, border)
        horizon = self._horizon_polygon(r_cn)
        if horizon is not None:
            cv2.fillConvexPoly(canvas, _fixed(horizon), self.scene.background_grey, cv2.LINE_8, 4)
        if deck is not None:
            self._draw_sides(canvas, r_cn, p, deck)
        if poly is not None:
            tex, m = self._deck_warp(r_cn, p, deck)
            grey = np.empty_like(canvas)
            for y0, y1, lo, hi, in_lo, in_hi in spans:
                if hi > lo:
                    _warp_into(grey, tex, m, lo, y0, hi, y1)
            _composite(canvas, grey, _edge_lines(poly))
        return canvas

    def _floor_warp(self, r_cn, p):
        """The floor's mip level, its canvas -> texel map and the border mode it needs."""
        fl = self._floor
        rows0, cols0 = fl.tile_px
        s = fl.texel_n_m
        axis = r_cn[2]                                    # optical axis in NED
        dist = -p[2] / max(axis[2], 0.2)
        centre = p[:2] + axis[:2] * dist if axis[2] > 0.2 else p[:2]
        # Shift by whole tiles so the view centre lies in the middle tile of the repeats:
        # texel column c of the infinite tiling is column c - kx cols0 of the array.
        col_inf = centre[1] / s + (cols0 - 1) / 2
        row_inf = (rows0 - 1) / 2 - centre[0] / s
        mid = (fl.repeats - 1) / 2
        kx = math.floor(col_inf / cols0 - mid)
        ky = math.floor(row_inf / rows0 - mid)
        e0 = (kx * cols0 - (cols0 - 1) / 2) * s
        n0 = ((rows0 - 1) / 2 - ky * rows0) * s
        k = fl.level_for(dist, self.camera.fx_px, self.scene.mip_bias)
        tex = fl.levels[k]
        m = np.linalg.inv(self._homography(r_cn, p, 0.0, n0, e0, s, s, 2.0 ** k))
        w, h = self.canvas_size
        c = m @ np.array([[0.0, w - 1, w - 1, 0.0], [0.0, 0.0, h - 1, h - 1], [1.0, 1.0, 1.0, 1.0]])
        inside = bool(np.all(c[2] > 0)
                      and np.all((c[0] >= 0) & (c[0] <= (tex.shape[1] - 1) * c[2]))
                      and np.all((c[1] >= 0) & (c[1] <= (tex.shape[0] - 1) * c[2])))
        return tex, m, cv2.BORDER_REPLICATE if inside else cv2.BORDER_WRAP

    def _deck_polygon(self, r_cn, p, deck):
        """The deck top on the canvas (convex, near-clipped), or None when not seen from above."""
        height, c_n, c_e, half = deck
        if not p[2] < -height - 1e-6:
            return None
        sq = np.array([[half, -half], [half, half], [-half, half], [-half, -half]]) + [c_n, c_e]
        top = np.column_stack([sq, np.full(4, -height)])
        cam = _clip_polygon((top - p) @ r_cn.T, lambda c: c[2] - NEAR_M)
        if len(cam) < 3:
            return None
        px = self._project(cam)
        w, h = self.canvas_size
        if px[:, 0].max() < -2 or px[:, 1].max() < -2 or px[:, 0].min() > w + 1 or px[:, 1].min() > h + 1:
            return None
        return px

    def _deck_warp(self, r_cn, p, deck):
        height, c_n, c_e, half = deck
        surf = self._deck(half)
        dist = (-height - p[2]) / max(r_cn[2, 2], 0.2)
        k = surf.level_for(dist, self.camera.fx_px, self.scene.mip_bias)
        n0 = c_n + half - 0.5 * surf.texel_n_m          # level-0 texel (0, 0): the NW corner texel
        e0 = c_e - half + 0.5 * surf.texel_e_m
        m0 = np.linalg.inv(self._homography(r_cn, p, -height, n0, e0, surf.texel_n_m,
                                            surf.texel_e_m, 1.0))
        # canvas -> level-k texel of the padded pyramid (level-0 texel c is 2**k c_k).
        return surf.levels[k], np.diag([0.5 ** k, 0.5 ** k, 1.0]) @ _translate(surf.pad_px, surf.pad_px) @ m0

    def _draw_sides(self, canvas, r_cn, p, deck):
        """The box sides below the deck, seen only from outside the footprint."""
        height, c_n, c_e, half = deck
        if height <= 1e-6 or (abs(p[0] - c_n) < half and abs(p[1] - c_e) < half):
            return
        sq = np.array([[half, -half], [half, half], [-half, half], [-half, -half]]) + [c_n, c_e]
        box = np.vstack([np.column_stack([sq, np.full(4, -height)]), np.column_stack([sq, np.zeros(4)])])
        cam = (box - p) @ r_cn.T
        edges = [(i, (i + 1) % 4) for i in range(4)] + [(i + 4, (i + 1) % 4 + 4) for i in range(4)] \
            + [(i, i + 4) for i in range(4)]
        pts = [c for c in cam if c[2] >= NEAR_M]
        for a, b in edges:
            za, zb = cam[a, 2] - NEAR_M, cam[b, 2] - NEAR_M
            if (za >= 0) != (zb >= 0):
                pts.append(cam[a] + (cam[b] - cam[a]) * (za / (za - zb)))
        if len(pts) >= 3:
            hull = cv2.convexHull(self._project(np.array(pts)).astype(np.float32))
            cv2.fillConvexPoly(canvas, _fixed(hull.reshape(-1, 2)), self.scene.platform.side_grey,
                               cv2.LINE_AA, 4)

    def _shadow_factor(self, p, r_cn, t_s, platform) -> np.ndarray | None:
        fx = self.scene.effects
        if fx.shadow_depth <= 0.0:
            return None
        d = self._grid_rays @ r_cn                        # NED directions, one per grid cell
        dz = d[:, 2]
        ok = dz > HORIZON_EPS
        t = np.where(ok, -p[2] / np.where(ok, dz, 1.0), 0.0)
        if platform is not None:
            height = float(platform.height_m(t_s))
            c_n, c_e = (float(v) for v in platform.centre_ned_m(t_s))
            half = float(platform.params.half_size_m)
            if p[2] < -height:
                td = (-height - p[2]) / np.where(ok, dz, 1.0)
                on = ok & (np.abs(p[0] + td * d[:, 0] - c_n) <= half) & (
                    np.abs(p[1] + td * d[:, 1] - c_e) <= half)
                t = np.where(on, td, t)
        centre = np.asarray(fx.shadow_start_ned_m) + np.asarray(fx.shadow_velocity_ned_m_s) * t_s
        a, b = fx.shadow_semi_axes_m
        dn, de = p[0] + t * d[:, 0] - centre[0], p[1] + t * d[:, 1] - centre[1]
        rho = np.sqrt((dn / a) ** 2 + (de / b) ** 2)
        inside = np.clip(0.5 - (rho - 1.0) * min(a, b) / fx.shadow_softness_m, 0.0, 1.0)
        factor = np.where(ok, 1.0 - fx.shadow_depth * inside, 1.0).astype(np.float32)
        return cv2.resize(factor.reshape(self._grid_shape),
                          (self.camera.width_px, self.camera.height_px),
                          interpolation=cv2.INTER_LINEAR)

    def _finish(self, canvas, p, q, t_s, platform) -> np.ndarray:
        img = cv2.remap(canvas, self._map1, self._map2, cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        factor = self._shadow_factor(np.asarray(p, float), self.r_camera_from_ned(q), t_s, platform)
        if factor is not None:
            img = cv2.multiply(img, factor, dtype=cv2.CV_8U)
        return img

    def render(self, position_ned_m, q_body_to_ned, t_s: float, platform=None) -> np.ndarray:
        """The ideal image (shadow included, no sensor effects): uint8, height x width."""
        canvas = self._canvas(position_ned_m, q_body_to_ned, t_s, platform)
        return self._finish(canvas, position_ned_m, q_body_to_ned, t_s, platform)

    # ---- capture ----------------------------------------------------------------------
    def expose(self, position_ned_m, q_body_to_ned, velocity_ned_m_s, omega_body_rad_s,
               t_end_s: float, platform=None) -> Frame | None:
        """One frame whose exposure ends at ``t_end_s`` at the given pose; None if dropped."""
        fx = self.scene.effects
        seq = self.seq
        self.seq += 1
        dropped = fx.drop_prob > 0.0 and self.rng.random() < fx.drop_prob
        self._advance_drift(t_end_s)
        if dropped:
            self.counters["dropped"] += 1
            return None
        p = np.asarray(position_ned_m, dtype=float)
        q = np.asarray(q_body_to_ned, dtype=float)
        t_mid = t_end_s - 0.5 * fx.exposure_s
        if fx.exposure_s > 0.0 and fx.blur_samples > 1:
            v = np.asarray(velocity_ned_m_s, dtype=float)
            om = np.asarray(omega_body_rad_s, dtype=float)
            acc = np.zeros(self.canvas_size[::-1], np.float32)
            for i in range(fx.blur_samples):
                tau = fx.exposure_s * (i + 0.5) / fx.blur_samples
                acc += self._canvas(p - v * tau, integrate(q, om, -tau), t_end_s - tau, platform)
            canvas = cv2.convertScaleAbs(acc, alpha=1.0 / fx.blur_samples)
            p_mid, q_mid = p - v * (t_end_s - t_mid), integrate(q, om, t_mid - t_end_s)
            img = self._finish(canvas, p_mid, q_mid, t_mid, platform)
        else:
            img = self.render(p, q, t_mid, platform)
        img = self._sensor(img)
        self.counters["captured"] += 1
        return Frame(img, float(t_mid), seq)

    def capture(self, world) -> Frame | None:
        """The frame whose exposure ends now (``world.t_s``), from the world's true state."""
        if world.truth is not None:
            tr = world.truth
            p, v, q, om = tr.position_ned_m[-1], tr.velocity_ned_m_s[-1], tr.q[-1], tr.omega_body_rad_s[-1]
        else:
            p, v, q, om = world.x[0:3], world.x[3:6], world.x[6:10], world.x[10:13]
        return self.expose(p, q, v, om, world.t_s, world.platform)

    def _advance_drift(self, t_s: float):
        fx = self.scene.effects
        dt = 0.0 if self._t_last is None else max(t_s - self._t_last, 0.0)
        self._t_last = t_s
        if fx.drift_gain_sigma <= 0.0 and fx.drift_offset_sigma_grey <= 0.0:
            return
        decay = math.exp(-dt / fx.drift_tau_s)
        sig = np.array([fx.drift_gain_sigma, fx.drift_offset_sigma_grey])
        self._drift = self._drift * decay + sig * math.sqrt(1.0 - decay * decay) * \
            self.rng.standard_normal(2)

    @property
    def drift(self) -> tuple[float, float]:
        """The current (contrast gain, brightness offset in grey levels)."""
        return 1.0 + float(self._drift[0]), float(self._drift[1])

    def _sensor(self, img: np.ndarray) -> np.ndarray:
        fx = self.scene.effects
        gain, offset = self.drift
        beta = 128.0 * (1.0 - gain) + offset
        if fx.noise_sigma_grey > 0.0:
            raw = np.frombuffer(self.rng.bytes(img.size), np.uint8).reshape(img.shape)
            noise = cv2.LUT(raw, self._noise_lut)
            return cv2.addWeighted(img, gain, noise, 1.0, beta, dtype=cv2.CV_8U)
        if gain != 1.0 or beta != 0.0:
            return cv2.addWeighted(img, gain, img, 0.0, beta)
        return img
