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

How a frame is made (1.1-1.5 ms at 640x480 on one core, ~1.9 ms with noise, drift and
shadow; see the benchmark):

1. Fixed per camera: each output pixel's ray, as its point on an undistorted *canvas* with
   the same focal length (``K'``: ``K`` with a shifted principal point), found once by
   Newton's method on OpenCV's distortion model (to 1e-9) and stored as int16 offsets
   from the pixel (1/512 px here).  The lens is therefore exact per (3.9).
2. Per frame, per plane: texel ``(c, r, 1)`` maps to the plane point ``X - p = B (c, r, 1)``
   with ``B = [[0, -s, n0 - p_n], [s, 0, e0 - p_e], [0, 0, z0 - p_d]]``, hence to the canvas
   point ``~ K' R_cn B (c, r, 1)``: a homography ``H``, and ``H^-1`` takes each pixel's
   canvas point to its texel.  The deck top is a convex polygon on the canvas (its corners
   projected, near-clipped at ``z_c >= 1 cm``), so "does the ray hit the deck" is a few
   half-plane tests on the canvas point, and its signed distance from the edges gives
   the anti-aliased coverage; the box sides' silhouette likewise (the sides are drawn only
   from outside the footprint).  Rays with a down component (of the unit ray) below
   ``HORIZON_EPS`` see ``background_grey``.
3. A numba kernel (vectorised; :func:`_map_kernel`) writes, per pixel, where to sample an
   *atlas* holding every texture level (:class:`_Atlas`): the deck, else a side, else the
   floor (wrapped on the repeated, periodic tile), else the background; then one
   ``cv2.remap`` (bilinear) samples it.  Rows are cut into segments of ``SEG`` pixels that
   are classified per frame from their middle pixel and radius (all deck / all side / all
   floor / near an edge), so only segments near an edge run every test; there the pixels
   within half a pixel of an edge are re-rendered with the blend (:func:`_fix_edges`:
   floor or background, then side, then deck, each with coverage
   ``prod_i clip(0.5 + d_i, 0, 1)``, d_i the signed distance in canvas pixels from edge i).
4. Effects in one more vectorised pass (:func:`_finish_kernel`): the shadow, the contrast
   and brightness drift and the sensor noise.

Anti-aliasing: each texture is a mip pyramid; each plane uses the level
whose texel best matches the pixel footprint (distance along the optical
axis / f) at the image centre, ``round(log2(footprint / texel) + mip_bias)``.

Realism (:class:`EffectsParams`, all drawn from the ``numpy.random.Generator``
passed in, so a run repeats from its seed): a moving soft shadow (an ellipse
fixed in NED, moving at constant velocity, darkening by ``shadow_depth``;
part of :meth:`Camera.render`; exact per pixel near edges and where it changes fast,
else interpolated linearly over 8 px along the row, and skipped where it cannot reach:
:func:`_shadow_touch`), and in :meth:`Camera.expose` / ``capture``:
motion blur (mean of ``blur_samples`` sub-frame renders across
``exposure_s``, the poses extrapolated back from the end of exposure with
the true velocity and body rate), brightness and contrast drift
(Ornstein-Uhlenbeck walks with stationary std ``drift_*`` and time constant
``drift_tau_s``: ``out = g (in - 128) + 128 + b``), sensor noise (Gaussian,
``noise_sigma_grey``; one random byte a pixel (the generator's raw 64-bit words) through
a 256-level quantised Gaussian truncated at 2.66 sigma, evaluated as a fitted odd
polynomial (within 0.023 sigma of it, scaled to the exact std), because a float normal
per pixel would cost 3 ms and a table lookup does not vectorise), and dropped frames
(``drop_prob``; the frame is not returned but its ``seq`` is used, so the receiver
sees a gap).  A frame's ``t_capture_s`` is the middle of its exposure, in sim time.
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
_UNIT_SQUARE = np.array([[1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0], [-1.0, -1.0, 0.0]])
HORIZON_EPS = 1e-3       # rays with a down component below this miss the planes
FLOOR_SPAN_M = 8.0       # the floor tile is repeated to span at least this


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


def _edge_lines(poly_px: np.ndarray) -> np.ndarray:
    """Unit-normal edge lines of a convex polygon, positive inside."""
    pts = np.asarray(poly_px, dtype=float).tolist()
    cx = sum(x for x, _ in pts) / len(pts)
    cy = sum(y for _, y in pts) / len(pts)
    out = []
    for i, (x0, y0) in enumerate(pts):
        x1, y1 = pts[(i + 1) % len(pts)]
        dx, dy = x1 - x0, y1 - y0
        length = math.hypot(dx, dy)
        if length < 1e-9:
            continue
        a, b = -dy / length, dx / length
        c = -(a * x0 + b * y0)
        if a * cx + b * cy + c < 0:
            a, b, c = -a, -b, -c
        out.append((a, b, c))
    return np.array(out, dtype=float).reshape(-1, 3)


# ---- per-frame kernels ------------------------------------------------------------------
# The per-frame scalars travel in one float32 vector P (indices below); the deck and side
# polygons as ND and NS edge lines (a, b, c) in canvas pixels, positive inside (unused ones
# are (0, 0, +BIG), always inside; an absent polygon has one line (0, 0, -BIG)).
#
# Output rows are cut into segments of SEG pixels.  For each, the canvas point of its middle
# pixel and the radius R of its pixels' canvas points about it are fixed; the edge lines
# are unit-normal, so if a polygon's signed distance there exceeds R + 1/2 the whole
# segment is inside it, and if it is below -(R + 1/2) outside (and no pixel is within
# half a pixel of its edge).  Segments are classified per frame; only the "general" ones
# (near an edge) pay for every test.  The pixel loops have no loops over lines inside, so
# LLVM vectorises them.
ND, NS = 6, 8
BIG = 1e6
SEG = 32
SEG_FLOOR, SEG_DECK, SEG_SIDE, SEG_GENERAL = 0, 1, 2, 3
(P_F, P_FW, P_FH, P_FX, P_FY, P_D, P_DC0, P_DC1, P_DR0, P_DR1, P_DX, P_DY, P_BGX, P_BGY,
 P_SX, P_SY, P_HL, P_KI, P_EPS2, P_SHF, P_SHD, P_SHK, P_SHDEPTH, P_BG, P_SIDE, P_SIMPLE,
 P_LEN) = (0, 9, 10, 11, 12, 13, 22, 23, 24, 25, 26, 27, 28, 29,
           30, 31, 32, 35, 39, 40, 44, 48, 49, 50, 51, 52, 53)
_FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}     # no "nnan"/"ninf": rays can miss


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy", boundscheck=False)
def _classify(cls, seg_u, seg_v, seg_r, DL, SL):
    """Per segment: SEG_DECK, SEG_SIDE or SEG_FLOOR if every pixel is that for sure (a
    floor segment may still hold background), else SEG_GENERAL."""
    a0, b0, c0, a1, b1, c1, a2, b2, c2 = DL[0], DL[1], DL[2], DL[3], DL[4], DL[5], DL[6], DL[7], DL[8]
    a3, b3, c3, a4, b4, c4, a5, b5, c5 = (DL[9], DL[10], DL[11], DL[12], DL[13], DL[14], DL[15],
                                          DL[16], DL[17])
    s0, t0, q0, s1, t1, q1, s2, t2, q2 = SL[0], SL[1], SL[2], SL[3], SL[4], SL[5], SL[6], SL[7], SL[8]
    s3, t3, q3, s4, t4, q4, s5, t5, q5 = (SL[9], SL[10], SL[11], SL[12], SL[13], SL[14], SL[15],
                                          SL[16], SL[17])
    s6, t6, q6, s7, t7, q7 = SL[18], SL[19], SL[20], SL[21], SL[22], SL[23]
    for s in range(cls.size):
        u, v, r = seg_u[s], seg_v[s], seg_r[s]
        e = min(min(min(a0 * u + b0 * v + c0, a1 * u + b1 * v + c1),
                    min(a2 * u + b2 * v + c2, a3 * u + b3 * v + c3)),
                min(a4 * u + b4 * v + c4, a5 * u + b5 * v + c5))
        g = min(min(min(s0 * u + t0 * v + q0, s1 * u + t1 * v + q1),
                    min(s2 * u + t2 * v + q2, s3 * u + t3 * v + q3)),
                min(min(s4 * u + t4 * v + q4, s5 * u + t5 * v + q5),
                    min(s6 * u + t6 * v + q6, s7 * u + t7 * v + q7)))
        side = np.uint8(SEG_SIDE) if g > r else (np.uint8(SEG_FLOOR) if g < -r else np.uint8(SEG_GENERAL))
        cls[s] = np.uint8(SEG_DECK) if e > r else (side if e < -r else np.uint8(SEG_GENERAL))


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy", boundscheck=False)
def _map_kernel(mx, my, mixed, DX, DY, inv, w, P, DL, SL, cls, seg_start, seg_len, seg0, seg1):
    """Per output pixel: where to sample the atlas, and whether it straddles an edge.

    ``(col, row) + (DX, DY) * inv``: the pixel's canvas (undistorted) coordinates.  A pixel sees the deck top if
    it is inside every deck edge, else a box side if inside the side silhouette, else the
    floor if its ray points down, else the background block.  ``mixed`` (set in general
    segments only) marks pixels within half a pixel of a deck or side edge: :func:`_fix_edges`
    blends those.  ``P[P_SIMPLE]``: every ray in view hits the floor inside the repeated tile
    (floor segments then need no horizon test and no wrapping).
    """
    f00, f01, f02, f10, f11, f12, f20, f21, f22 = (P[0], P[1], P[2], P[3], P[4], P[5], P[6],
                                                   P[7], P[8])
    fw, fh, fox, foy = P[P_FW], P[P_FH], P[P_FX], P[P_FY]
    d00, d01, d02, d10, d11, d12, d20, d21, d22 = (P[13], P[14], P[15], P[16], P[17], P[18],
                                                   P[19], P[20], P[21])
    c_lo, c_hi, r_lo, r_hi, dox, doy = P[22], P[23], P[24], P[25], P[26], P[27]
    bgx, bgy, sdx, sdy = P[P_BGX], P[P_BGY], P[P_SX], P[P_SY]
    h0, h1, h2, k0, k1, k2, k3, eps2 = P[32], P[33], P[34], P[35], P[36], P[37], P[38], P[39]
    a0, b0, c0, a1, b1, c1, a2, b2, c2 = DL[0], DL[1], DL[2], DL[3], DL[4], DL[5], DL[6], DL[7], DL[8]
    a3, b3, c3, a4, b4, c4, a5, b5, c5 = (DL[9], DL[10], DL[11], DL[12], DL[13], DL[14], DL[15],
                                          DL[16], DL[17])
    s0, t0, q0, s1, t1, q1, s2, t2, q2 = SL[0], SL[1], SL[2], SL[3], SL[4], SL[5], SL[6], SL[7], SL[8]
    s3, t3, q3, s4, t4, q4, s5, t5, q5 = (SL[9], SL[10], SL[11], SL[12], SL[13], SL[14], SL[15],
                                          SL[16], SL[17])
    s6, t6, q6, s7, t7, q7 = SL[18], SL[19], SL[20], SL[21], SL[22], SL[23]
    one, half, zero = np.float32(1.0), np.float32(0.5), np.float32(0.0)
    ifw, ifh = one / fw, one / fh
    simple = P[P_SIMPLE] > zero
    for s in range(seg0, seg1):
        i0 = seg_start[s]
        i1 = i0 + seg_len[s]
        row0, vr = (i0 // w) * w, np.float32(i0 // w)
        kind = cls[s]
        if kind == SEG_DECK:
            for i in range(i0, i1):
                u, v = np.float32(i - row0) + DX[i] * inv, vr + DY[i] * inv
                jw = one / (d20 * u + d21 * v + d22)
                mx[i] = min(max((d00 * u + d01 * v + d02) * jw, c_lo), c_hi) + dox
                my[i] = min(max((d10 * u + d11 * v + d12) * jw, r_lo), r_hi) + doy
        elif kind == SEG_SIDE:
            for i in range(i0, i1):
                mx[i] = sdx
                my[i] = sdy
        elif kind == SEG_FLOOR and simple:
            for i in range(i0, i1):
                u, v = np.float32(i - row0) + DX[i] * inv, vr + DY[i] * inv
                iw = one / (f20 * u + f21 * v + f22)
                mx[i] = (f00 * u + f01 * v + f02) * iw + fox
                my[i] = (f10 * u + f11 * v + f12) * iw + foy
        elif kind == SEG_FLOOR:
            for i in range(i0, i1):
                u, v = np.float32(i - row0) + DX[i] * inv, vr + DY[i] * inv
                down = h0 * u + h1 * v + h2
                xn, yn = k0 * u + k1, k2 * v + k3
                ground = (down > zero) & (down * down > eps2 * (xn * xn + yn * yn + one))
                iw = one / (f20 * u + f21 * v + f22)
                c = (f00 * u + f01 * v + f02) * iw
                r = (f10 * u + f11 * v + f12) * iw
                c = min(max(c - fw * np.floor(c * ifw), zero), fw) + fox      # periodic tile
                r = min(max(r - fh * np.floor(r * ifh), zero), fh) + foy
                mx[i] = c if ground else bgx
                my[i] = r if ground else bgy
        else:
            for i in range(i0, i1):
                u, v = np.float32(i - row0) + DX[i] * inv, vr + DY[i] * inv
                down = h0 * u + h1 * v + h2
                xn, yn = k0 * u + k1, k2 * v + k3
                ground = (down > zero) & (down * down > eps2 * (xn * xn + yn * yn + one))
                iw = one / (f20 * u + f21 * v + f22)
                c = (f00 * u + f01 * v + f02) * iw
                r = (f10 * u + f11 * v + f12) * iw
                c = min(max(c - fw * np.floor(c * ifw), zero), fw) + fox
                r = min(max(r - fh * np.floor(r * ifh), zero), fh) + foy
                e = min(min(min(a0 * u + b0 * v + c0, a1 * u + b1 * v + c1),
                            min(a2 * u + b2 * v + c2, a3 * u + b3 * v + c3)),
                        min(a4 * u + b4 * v + c4, a5 * u + b5 * v + c5))
                g = min(min(min(s0 * u + t0 * v + q0, s1 * u + t1 * v + q1),
                            min(s2 * u + t2 * v + q2, s3 * u + t3 * v + q3)),
                        min(min(s4 * u + t4 * v + q4, s5 * u + t5 * v + q5),
                            min(s6 * u + t6 * v + q6, s7 * u + t7 * v + q7)))
                jw = one / (d20 * u + d21 * v + d22)
                dc = min(max((d00 * u + d01 * v + d02) * jw, c_lo), c_hi) + dox
                dr = min(max((d10 * u + d11 * v + d12) * jw, r_lo), r_hi) + doy
                if e > zero:
                    x, y = dc, dr
                elif g > zero:
                    x, y = sdx, sdy
                elif ground:
                    x, y = c, r
                else:
                    x, y = bgx, bgy
                mx[i] = x
                my[i] = y
                mixed[i] = np.uint8((abs(e) < half) | ((e < half) & (abs(g) < half)))


@njit(cache=True, inline="always")
def _bilinear(tex, x, y):
    x0, y0 = int(math.floor(x)), int(math.floor(y))
    ax, ay = x - x0, y - y0
    top = tex[y0, x0] * (1.0 - ax) + tex[y0, x0 + 1] * ax
    bottom = tex[y0 + 1, x0] * (1.0 - ax) + tex[y0 + 1, x0 + 1] * ax
    return top * (1.0 - ay) + bottom * ay


@njit(cache=True)
def _fix_edges(img, mixed, DX, DY, inv, w, P, DL, SL, atlas, cls, seg_start, seg_len):
    """Re-render the pixels that straddle an edge: floor (or background), then the box side
    and the deck top over it, each with coverage ``prod_i clip(0.5 + d_i, 0, 1)`` (d_i: the
    signed distance in canvas pixels from edge i, positive inside)."""
    fw, fh = np.float64(P[P_FW]), np.float64(P[P_FH])
    for s in range(cls.size):
        if cls[s] != SEG_GENERAL:
            continue
        i0 = seg_start[s]
        row0, vr = (i0 // w) * w, np.float32(i0 // w)
        for i in range(i0, i0 + seg_len[s]):
            if not mixed[i]:
                continue
            u = np.float64(np.float32(i - row0) + DX[i] * inv)
            v = np.float64(vr + DY[i] * inv)
            down = P[32] * u + P[33] * v + P[34]
            xn, yn = P[35] * u + P[36], P[37] * v + P[38]
            if down > 0.0 and down * down > P[P_EPS2] * (xn * xn + yn * yn + 1.0):
                z = P[6] * u + P[7] * v + P[8]
                c = (P[0] * u + P[1] * v + P[2]) / z
                r = (P[3] * u + P[4] * v + P[5]) / z
                c = min(max(c - fw * math.floor(c / fw), 0.0), fw)
                r = min(max(r - fh * math.floor(r / fh), 0.0), fh)
                base = _bilinear(atlas, c + P[P_FX], r + P[P_FY])
            else:
                base = np.float64(P[P_BG])
            cover = 1.0
            for k in range(NS):
                cover *= min(max(0.5 + SL[3 * k] * u + SL[3 * k + 1] * v + SL[3 * k + 2], 0.0), 1.0)
            base += cover * (P[P_SIDE] - base)
            cover = 1.0
            for k in range(ND):
                cover *= min(max(0.5 + DL[3 * k] * u + DL[3 * k + 1] * v + DL[3 * k + 2], 0.0), 1.0)
            if cover > 0.0:
                z = P[19] * u + P[20] * v + P[21]
                c = min(max((P[13] * u + P[14] * v + P[15]) / z, P[22]), P[23]) + P[P_DX]
                r = min(max((P[16] * u + P[17] * v + P[18]) / z, P[24]), P[25]) + P[P_DY]
                base += cover * (_bilinear(atlas, c, r) - base)
            img[i] = np.uint8(min(max(base + 0.5, 0.0), 255.0))


NOISE_TERMS = 12            # odd polynomial of degree 23 for the sensor noise


@njit(cache=True, inline="always")
def _gauss(byte, c):
    """The noise for one random byte: an odd polynomial in ``t = (byte - 127.5) / 128``
    fitted to the 256-level quantised Gaussian (:meth:`Camera._noise_poly`)."""
    t = byte * np.float32(1.0 / 128.0) - np.float32(127.5 / 128.0)
    s = t * t
    acc = c[11]
    acc = acc * s + c[10]
    acc = acc * s + c[9]
    acc = acc * s + c[8]
    acc = acc * s + c[7]
    acc = acc * s + c[6]
    acc = acc * s + c[5]
    acc = acc * s + c[4]
    acc = acc * s + c[3]
    acc = acc * s + c[2]
    acc = acc * s + c[1]
    acc = acc * s + c[0]
    return acc * t


SHADOW_SAMPLES = 5          # per segment, for _shadow_touch


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy", boundscheck=False)
def _shadow_touch(touch, F, cls, SU, SV, P, seg_len):
    """Per segment, how :func:`_finish_kernel` applies the shadow: 0 not at all, 1 by linear
    interpolation between its factors ``F`` at the segment's pixels 0, 8, 16, 24 and last,
    2 exactly per pixel.

    The ellipse radius ``rho`` (normalised axes) is 1-Lipschitz in the normalised plane
    coordinates, so a pixel between two samples has ``rho >= min(rho_k) - max |E_k - E_k+1|``
    and the factor is 1 wherever ``rho >= 1 + 0.5 softness / min(a, b)``: then 0.  The
    factor changes by at most ``step * min(a, b) / softness`` between samples: if that is
    at most 1/4 (a soft edge over 8 px) interpolate, else (and in general segments, those
    with rays above the horizon, or short ones) compute it per pixel.
    """
    f00, f01, f02, f10, f11, f12, f20, f21, f22 = (P[0], P[1], P[2], P[3], P[4], P[5], P[6],
                                                   P[7], P[8])
    d00, d01, d02, d10, d11, d12, d20, d21, d22 = (P[13], P[14], P[15], P[16], P[17], P[18],
                                                   P[19], P[20], P[21])
    h0, h1, h2 = P[32], P[33], P[34]
    fa, fb, fc, fd = P[40], P[41], P[42], P[43]
    da, db, dc_, dd = P[44], P[45], P[46], P[47]
    kk, depth = P[48], P[49]
    one, half, zero = np.float32(1.0), np.float32(0.5), np.float32(0.0)
    reach = one + half / kk
    n = cls.size
    EX, EY = np.empty((SHADOW_SAMPLES, n), np.float32), np.empty((SHADOW_SAMPLES, n), np.float32)
    below = np.zeros(n, np.bool_)
    for k in range(SHADOW_SAMPLES):             # the samples' normalised plane coordinates
        su, sv, ex_, ey_, fk = SU[k], SV[k], EX[k], EY[k], F[k]
        for s in range(n):
            u, v = su[s], sv[s]
            iw = one / (f20 * u + f21 * v + f22)
            jw = one / (d20 * u + d21 * v + d22)
            deck = cls[s] == SEG_DECK
            ex = da * ((d10 * u + d11 * v + d12) * jw) + db if deck else fa * ((f10 * u + f11 * v + f12) * iw) + fb
            ey = dc_ * ((d00 * u + d01 * v + d02) * jw) + dd if deck else fc * ((f00 * u + f01 * v + f02) * iw) + fd
            ex_[s], ey_[s] = ex, ey
            fk[s] = one - depth * min(max(half - (np.sqrt(ex * ex + ey * ey) - one) * kk, zero), one)
            below[s] |= (h0 * u + h1 * v + h2) <= zero
    for s in range(n):
        lo = min(min(min(EX[0, s] ** 2 + EY[0, s] ** 2, EX[1, s] ** 2 + EY[1, s] ** 2),
                      min(EX[2, s] ** 2 + EY[2, s] ** 2, EX[3, s] ** 2 + EY[3, s] ** 2)),
                 EX[4, s] ** 2 + EY[4, s] ** 2)
        step = max(max((EX[1, s] - EX[0, s]) ** 2 + (EY[1, s] - EY[0, s]) ** 2,
                       (EX[2, s] - EX[1, s]) ** 2 + (EY[2, s] - EY[1, s]) ** 2),
                   max((EX[3, s] - EX[2, s]) ** 2 + (EY[3, s] - EY[2, s]) ** 2,
                       (EX[4, s] - EX[3, s]) ** 2 + (EY[4, s] - EY[3, s]) ** 2))
        lo, step = np.sqrt(lo), np.sqrt(step)
        reached = lo - step < reach
        exact = below[s] | (cls[s] == SEG_GENERAL) | (seg_len[s] != SEG) | (step * kk > 0.25)
        touch[s] = np.uint8(2 if exact & (reached | (cls[s] == SEG_GENERAL) | below[s]) else
                            (1 if reached & ~exact else 0))


@njit(cache=True, fastmath=_FASTMATH, error_model="numpy", boundscheck=False)
def _finish_kernel(out, img, DX, DY, inv, w, P, DL, gain, beta, raw, nc, shadow, cls, touch, F,
                   seg_start, seg_len):
    """``out = sat(round(img * shadow * gain + beta + noise(raw)))``, per pixel.

    The shadow factor is ``1 - depth * clip(0.5 - (rho - 1) min(a, b) / softness, 0, 1)``
    with ``rho`` the ellipse radius of the point the ray hits (deck top, else the floor;
    the factor is 1 for the background); ``P[P_SHF:P_SHF + 4]`` and ``P[P_SHD:P_SHD + 4]``
    map floor and deck texel coordinates (before wrapping) to the ellipse's normalised axes.
    Each segment kind has its own branch-free loop, so LLVM vectorises them; segments the
    shadow cannot reach (``touch``, :func:`_shadow_touch`) skip it.
    """
    f00, f01, f02, f10, f11, f12, f20, f21, f22 = (P[0], P[1], P[2], P[3], P[4], P[5], P[6],
                                                   P[7], P[8])
    d00, d01, d02, d10, d11, d12, d20, d21, d22 = (P[13], P[14], P[15], P[16], P[17], P[18],
                                                   P[19], P[20], P[21])
    h0, h1, h2, k0, k1, k2, k3, eps2 = P[32], P[33], P[34], P[35], P[36], P[37], P[38], P[39]
    fa, fb, fc, fd = P[40], P[41], P[42], P[43]
    da, db, dc_, dd = P[44], P[45], P[46], P[47]
    kk, depth = P[48], P[49]
    a0, b0, c0, a1, b1, c1, a2, b2, c2 = DL[0], DL[1], DL[2], DL[3], DL[4], DL[5], DL[6], DL[7], DL[8]
    a3, b3, c3, a4, b4, c4, a5, b5, c5 = (DL[9], DL[10], DL[11], DL[12], DL[13], DL[14], DL[15],
                                          DL[16], DL[17])
    one, half, zero, top = np.float32(1.0), np.float32(0.5), np.float32(0.0), np.float32(255.0)
    g, b = np.float32(gain), np.float32(beta) + half
    for s in range(cls.size):
        i0 = seg_start[s]
        i1 = i0 + seg_len[s]
        row0, vr = (i0 // w) * w, np.float32(i0 // w)
        kind = cls[s]
        mode = touch[s] if shadow else 0
        if mode == 0:
            for i in range(i0, i1):
                out[i] = np.uint8(min(max(img[i] * g + b + _gauss(raw[i], nc), zero), top))
        elif mode == 1:               # SEG pixels: samples at 0, 8, 16, 24, SEG - 1
            q0, q1, q2, q3, q4 = F[0, s], F[1, s], F[2, s], F[3, s], F[4, s]
            m0, m1, m2 = (q1 - q0) * np.float32(0.125), (q2 - q1) * np.float32(0.125), (q3 - q2) * np.float32(0.125)
            m3 = (q4 - q3) * np.float32(1.0 / (SEG - 25))
            for i in range(i0, i1):
                j = np.float32(i - i0)
                fac = q0 + m0 * j
                fac = q1 + m1 * (j - np.float32(8.0)) if j >= np.float32(8.0) else fac
                fac = q2 + m2 * (j - np.float32(16.0)) if j >= np.float32(16.0) else fac
                fac = q3 + m3 * (j - np.float32(24.0)) if j >= np.float32(24.0) else fac
                val = img[i] * fac * g + b + _gauss(raw[i], nc)
                out[i] = np.uint8(min(max(val, zero), top))
        elif kind == SEG_DECK:
            for i in range(i0, i1):
                u, v = np.float32(i - row0) + DX[i] * inv, vr + DY[i] * inv
                iw = one / (d20 * u + d21 * v + d22)
                ex = da * ((d10 * u + d11 * v + d12) * iw) + db
                ey = dc_ * ((d00 * u + d01 * v + d02) * iw) + dd
                inside = min(max(half - (np.sqrt(ex * ex + ey * ey) - one) * kk, zero), one)
                val = img[i] * (one - depth * inside) * g + b + _gauss(raw[i], nc)
                out[i] = np.uint8(min(max(val, zero), top))
        elif kind == SEG_GENERAL:
            for i in range(i0, i1):
                u, v = np.float32(i - row0) + DX[i] * inv, vr + DY[i] * inv
                down = h0 * u + h1 * v + h2
                xn, yn = k0 * u + k1, k2 * v + k3
                ground = (down > zero) & (down * down > eps2 * (xn * xn + yn * yn + one))
                iw = one / (f20 * u + f21 * v + f22)
                jw = one / (d20 * u + d21 * v + d22)
                e = min(min(min(a0 * u + b0 * v + c0, a1 * u + b1 * v + c1),
                            min(a2 * u + b2 * v + c2, a3 * u + b3 * v + c3)),
                        min(a4 * u + b4 * v + c4, a5 * u + b5 * v + c5))
                on = e > zero
                fex = fa * ((f10 * u + f11 * v + f12) * iw) + fb
                fey = fc * ((f00 * u + f01 * v + f02) * iw) + fd
                dex = da * ((d10 * u + d11 * v + d12) * jw) + db
                dey = dc_ * ((d00 * u + d01 * v + d02) * jw) + dd
                ex = dex if on else fex
                ey = dey if on else fey
                inside = min(max(half - (np.sqrt(ex * ex + ey * ey) - one) * kk, zero), one)
                fac = one - depth * inside
                val = img[i] * (fac if (on | ground) else one) * g + b + _gauss(raw[i], nc)
                out[i] = np.uint8(min(max(val, zero), top))
        else:
            for i in range(i0, i1):
                u, v = np.float32(i - row0) + DX[i] * inv, vr + DY[i] * inv
                down = h0 * u + h1 * v + h2
                xn, yn = k0 * u + k1, k2 * v + k3
                ground = (down > zero) & (down * down > eps2 * (xn * xn + yn * yn + one))
                iw = one / (f20 * u + f21 * v + f22)
                ex = fa * ((f10 * u + f11 * v + f12) * iw) + fb
                ey = fc * ((f00 * u + f01 * v + f02) * iw) + fd
                inside = min(max(half - (np.sqrt(ex * ex + ey * ey) - one) * kk, zero), one)
                fac = one - depth * inside
                val = img[i] * (fac if ground else one) * g + b + _gauss(raw[i], nc)
                out[i] = np.uint8(min(max(val, zero), top))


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


def _lines_vector(lines, n: int) -> np.ndarray:
    """Edge lines padded to ``n`` as a flat float32 vector (see the kernels)."""
    out = np.zeros(3 * n)
    out[2::3] = BIG
    if lines is None or len(lines) == 0:
        out[2] = -BIG
    else:
        if len(lines) > n:
            raise ValueError(f"a polygon with {len(lines)} edges (at most {n})")
        out[:3 * len(lines)] = np.asarray(lines).ravel()
    return out.astype(np.float32)


def _simplify_convex(poly: np.ndarray, n_max: int) -> np.ndarray:
    """A convex polygon without (near-)duplicate or collinear vertices, at most ``n_max``
    of them: while too many, drop the vertex whose triangle with its neighbours is smallest
    (the polygon then shrinks by that triangle, a sliver for a near-collinear vertex)."""
    poly = np.asarray(poly, dtype=float)
    prev, nxt = np.roll(poly, 1, axis=0), np.roll(poly, -1, axis=0)
    areas = np.abs((poly[:, 0] - prev[:, 0]) * (nxt[:, 1] - prev[:, 1])
                   - (poly[:, 1] - prev[:, 1]) * (nxt[:, 0] - prev[:, 0])) / 2
    if len(poly) <= n_max and areas.min() > 1e-6:
        return poly
    pts = list(poly)

    def area(i):
        a, b, c = pts[i - 1], pts[i], pts[(i + 1) % len(pts)]
        return abs((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])) / 2
    while len(pts) > 3:
        areas = [area(i) for i in range(len(pts))]
        i = int(np.argmin(areas))
        if areas[i] > 1e-6 and len(pts) <= n_max:
            break
        pts.pop(i)
    return np.array(pts)


class _Atlas:
    """Every texture level in one 8-bit image, so that one ``cv2.remap`` samples them all.

    Items are stacked in columns: the floor levels (each with two extra wrapped columns and
    rows, so a bilinear tap just past the tile's end reads its start), the deck levels, and
    two 4x4 blocks of the background and side greys.  ``*_xy``: each item's top-left corner.

    Memory: the atlas is the only full copy of the textures (the surfaces' ``levels`` are
    views of it).  It is laid out from the level shapes alone (:meth:`layout`), and the
    floor pyramid is built straight into it from the tile (:meth:`build_floor`), one level
    at a time, so that no tiled or padded copy of the floor is ever made.
    """

    @staticmethod
    def layout(floor_shapes, decks):
        """``floor_shapes``: (rows, cols) per floor level; ``decks``: (key, level shapes).
        Returns (top-left corner per item, height, width); raises if too big for remap."""
        items = [(("floor", k), (r + 2, c + 2)) for k, (r, c) in enumerate(floor_shapes)]
        for key, shapes in decks:
            items += [(("deck", key, k), tuple(shp)) for k, shp in enumerate(shapes)]
        items += [(("bg",), (4, 4)), (("side",), (4, 4))]
        height = max(shp[0] for _, shp in items)
        where, x, y, col_w = {}, 0, 0, 0
        for key, shp in items:
            if y + shp[0] > height:
                x, y, col_w = x + col_w, 0, 0
            where[key] = (x, y)
            y += shp[0]
            col_w = max(col_w, shp[1])
        width = x + col_w
        if max(width, height) >= 32767:
            raise ValueError(f"the textures need a {width}x{height} atlas; cv2.remap takes "
                             "sources under 32767 px a side: use smaller textures")
        return where, height, width

    def __init__(self, floor_shapes, decks, background_grey, side_grey):
        where, height, width = self.layout(floor_shapes, decks)
        self.image = np.zeros((height, width), np.uint8)
        self._where = where
        self._floor_shapes = [tuple(shp) for shp in floor_shapes]
        for key, grey in ((("bg",), background_grey), (("side",), side_grey)):
            x, y = where[key]
            self.image[y:y + 4, x:x + 4] = grey
        self.floor_xy = [where[("floor", k)] for k in range(len(floor_shapes))]
        self.deck_xy = {key: [where[("deck", key, k)] for k in range(len(shapes))]
                        for key, shapes in decks}
        self.bg_xy = tuple(c + 1.5 for c in where[("bg",)])
        self.side_xy = tuple(c + 1.5 for c in where[("side",)])

    def _view(self, key, shape):
        x, y = self._where[key]
        return self.image[y:y + shape[0], x:x + shape[1]]

    def build_floor(self, tile: np.ndarray, reps: int, max_levels: int) -> list[np.ndarray]:
        """Level 0 is ``np.tile(tile, (reps, reps))``, the others its pyramid, each with the
        wrapped border of ``np.pad(level, ((0, 2), (0, 2)), mode="wrap")``: made in place.
        Returns the levels (views, without the border)."""
        views = [self._view(("floor", k), shp) for k, shp in enumerate(self._floor_shapes)]
        rows, cols = tile.shape
        for i in range(reps):
            for j in range(reps):
                views[0][i * rows:(i + 1) * rows, j * cols:(j + 1) * cols] = tile
        textures.mip_pyramid(views[0], max_levels, periodic=True, out=views)
        for k, (rows, cols) in enumerate(self._floor_shapes):
            a = self._view(("floor", k), (rows + 2, cols + 2))
            a[rows:, :cols] = a[np.arange(rows, rows + 2) % rows, :cols]
            a[:, cols:] = a[:, np.arange(cols, cols + 2) % cols]
        return views

    def put_deck(self, key, levels) -> list[np.ndarray]:
        """Copy a deck's levels in; returns them as views of the atlas."""
        views = [self._view(("deck", key, k), lv.shape) for k, lv in enumerate(levels)]
        for v, lv in zip(views, levels):
            v[...] = lv
        return views


class Camera:
    """Renders the downward camera's view from the true pose."""

    def __init__(self, camera: CameraParams, scene: SceneParams = SceneParams(),
                 rng: np.random.Generator | None = None):
        self.camera, self.scene = camera, scene
        self.rng = np.random.default_rng(0) if rng is None else rng
        self._r_bc = np.asarray(camera.r_body_from_camera, dtype=float)
        self._build_distortion_map()
        self._decks: dict[float, _Surface] = {}
        self._atlas_decks: list[float] = []
        self._atlas: _Atlas | None = None
        self._floor = self._build_floor(scene.floor)
        self._new_atlas()
        n = camera.width_px * camera.height_px
        self._mx, self._my = np.empty(n, np.float32), np.empty(n, np.float32)
        self._mixed = np.empty(n, np.uint8)
        self._noise_poly = self._gaussian_poly(scene.effects.noise_sigma_grey)
        self._no_noise_poly = tuple(np.float32(0.0) for _ in range(NOISE_TERMS))
        self._no_noise = np.zeros(n, np.uint8)
        self._zero_params = np.zeros(P_LEN, np.float32)
        self._no_lines = _lines_vector(None, ND)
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
        # Each output pixel's canvas coordinates: where its ray meets the canvas plane.
        # Each output pixel's canvas coordinates (where its ray meets the canvas plane) as
        # (column, row) + (dx, dy) / scale, the offsets in int16: half the memory traffic of
        # float32 coordinates, and finer than the 1/32 px of OpenCV's fixed-point maps.
        du, dv = uu - ox - np.arange(w), vv - oy - np.arange(h)[:, None]
        big = max(float(np.abs(du).max()), float(np.abs(dv).max()), 1.0)
        scale = 2.0 ** min(math.floor(math.log2(32000.0 / big)), 12)
        if scale < 32:
            raise ValueError(f"the distortion moves pixels by up to {big:.0f} px: too strong "
                             "for the renderer's int16 offset tables")
        self._dx = np.round(du * scale).astype(np.int16).reshape(-1)
        self._dy = np.round(dv * scale).astype(np.int16).reshape(-1)
        self._dinv = np.float32(1.0 / scale)
        self._w64 = np.uint64(w)
        x0, x1 = float(uu.min() - ox) - 0.01, float(uu.max() - ox) + 0.01
        y0, y1 = float(vv.min() - oy) - 0.01, float(vv.max() - oy) + 0.01
        self._canvas_box = np.array([[x0, x1, x1, x0], [y0, y0, y1, y1], [1.0, 1.0, 1.0, 1.0]])
        self._box_eps = 2 * HORIZON_EPS * np.linalg.norm(self._k_canvas_inv @ self._canvas_box, axis=0)
        ki = self._k_canvas_inv
        self._p_template = np.zeros(P_LEN)
        self._p_template[P_KI:P_KI + 4] = (ki[0, 0], ki[0, 2], ki[1, 1], ki[1, 2])
        self._p_template[P_EPS2] = HORIZON_EPS ** 2
        self._p_template[P_BG] = self.scene.background_grey
        self._p_template[P_SIDE] = self.scene.platform.side_grey
        fx = self.scene.effects
        self._p_template[P_SHK] = min(fx.shadow_semi_axes_m) / fx.shadow_softness_m
        self._p_template[P_SHDEPTH] = fx.shadow_depth
        self._p_template[P_D + 8] = 1.0              # a harmless deck homography when none
        uu = (np.arange(w, dtype=np.float32) + self._dx.reshape(h, w) * self._dinv).astype(float) + ox
        vv = (np.arange(h, dtype=np.float32)[:, None] + self._dy.reshape(h, w) * self._dinv).astype(float) + oy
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
        self._seg_start = np.concatenate(starts)[order].astype(np.uint64)   # unsigned: no wraparound
        self._seg_len = np.concatenate(lens)[order].astype(np.uint64)
        self._seg_u = np.concatenate(su)[order]
        self._seg_v = np.concatenate(sv)[order]
        self._seg_r = np.concatenate(sr)[order]
        self._cls = np.zeros(len(order), np.uint8)
        self._cls_for = None                 # the deck lines self._cls was classified with
        self._touch = np.ones(len(order), np.uint8)
        # Pixels 0, 8, 16, 24 and the last of each segment, for _shadow_touch.
        start, length = self._seg_start.astype(np.int64), self._seg_len.astype(np.int64)
        offsets = np.minimum(np.array([0, 8, 16, 24, SEG - 1])[:, None], length - 1)
        idx = start + offsets
        self._shadow_f = np.ones((SHADOW_SAMPLES, len(order)), np.float32)
        self._shadow_u = np.ascontiguousarray((uu - ox).reshape(-1)[idx], dtype=np.float32)
        self._shadow_v = np.ascontiguousarray((vv - oy).reshape(-1)[idx], dtype=np.float32)

    def _build_floor(self, p: FloorParams) -> _Surface:
        """The floor surface; its levels are made in the atlas (:meth:`_new_atlas`) from the
        tile, kept as ``_floor_tile`` (for a procedural floor, the array ``textures``
        caches)."""
        if p.texture == "procedural":
            tile = textures.procedural_floor(p.seed, p.size_px, p.texel_m, p.feature_min_m,
                                             p.feature_max_m)
        else:
            tile = textures.load_image(p.texture)
        # Repeat the tile (at least 2x2, at least ~8 m, at most 4096 texels a side); the
        # view is centred by whole-tile shifts, and wrapped on the repeats only when needed.
        tile_m = max(tile.shape) * p.texel_m
        reps = max(2, min(math.ceil(FLOOR_SPAN_M / tile_m), 4096 // max(tile.shape)))
        self._floor_tile = tile
        self._floor_shapes = textures.mip_shapes((reps * tile.shape[0], reps * tile.shape[1]),
                                                 self.scene.mip_levels, periodic=True)
        return _Surface(None, p.texel_m, p.texel_m, tile.shape, reps)

    def _new_atlas(self):
        """The atlas for the floor and every deck in ``_atlas_decks``.  The old one is
        dropped before the new one is allocated (so the two never coexist): the decks'
        levels are copied out of it first (they are small), the floor's remade from the
        tile (as fast as copying them)."""
        decks = [(h, self._deck(h)) for h in self._atlas_decks]
        _Atlas.layout(self._floor_shapes, [(h, [lv.shape for lv in s.levels]) for h, s in decks])
        for _, surf in decks:
            surf.levels = [np.array(lv) for lv in surf.levels]
        self._atlas = self._floor.levels = None
        atlas = _Atlas(self._floor_shapes, [(h, [lv.shape for lv in s.levels]) for h, s in decks],
                       self.scene.background_grey, self.scene.platform.side_grey)
        self._floor.levels = atlas.build_floor(self._floor_tile, self._floor.repeats,
                                               self.scene.mip_levels)
        for h, surf in decks:
            surf.levels = atlas.put_deck(h, surf.levels)
        self._atlas = atlas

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
        # A wide replicated border: the edge pixels' blend samples the deck texture up to
        # about a canvas pixel outside the deck (and coordinates are clamped to the border).
        pad = max(rows, cols) // 2 + 2
        padded = cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
        levels = textures.mip_pyramid(padded, self.scene.mip_levels, periodic=False)
        surf = _Surface(levels, size_m / rows, size_m / cols, pad_px=pad)
        self._decks[half_m] = surf
        return surf

    @staticmethod
    def _gaussian_poly(sigma: float) -> tuple:
        """Coefficients for :func:`_gauss`: the quantised Gaussian ``Phi^-1((i + 0.5) / 256)``
        of the 256 byte values (truncated at 2.66 sigma), fitted by an odd polynomial (to
        0.023 sigma; a polynomial, not a table, so the noise loop vectorises), then scaled so
        that the 256 values have exactly the std ``sigma`` (and mean 0: it is odd)."""
        from statistics import NormalDist
        q = np.array([NormalDist().inv_cdf((i + 0.5) / 256) for i in range(256)])
        t = (np.arange(256) - 127.5) / 128
        basis = np.stack([t ** (2 * k + 1) for k in range(NOISE_TERMS)], axis=1)
        c = np.linalg.lstsq(basis, q / q.std(), rcond=None)[0]
        gauss = getattr(_gauss, "py_func", _gauss)            # also under FLIGHTMATH_NOJIT
        values = gauss(np.arange(256, dtype=np.float32), tuple(np.float32(v) for v in c))
        scale = sigma / float(np.std(values.astype(float))) if sigma > 0 else 0.0
        return tuple(np.float32(v * scale) for v in c)

    # ---- geometry ---------------------------------------------------------------------
    def r_camera_from_ned(self, q_body_to_ned) -> np.ndarray:
        return (to_matrix(np.asarray(q_body_to_ned, dtype=float)) @ self._r_bc).T

    def _texel_map(self, r_cn, p, z0, n0, e0, s_n, s_e, scale):
        """Canvas pixel -> level texel (c, r, 1) for the plane z = z0: the inverse of the
        texel -> canvas homography ``K' R_cn B``, ``B = [[0, -s_n, n0 - p_n], [s_e, 0,
        e0 - p_e], [0, 0, z0 - p_d]]`` (s scaled to the level), i.e. ``B^-1 R_cn^T K'^-1``
        with ``B`` inverted by hand."""
        sn, se, z = s_n * scale, s_e * scale, z0 - p[2]
        b_inv = np.array([[0.0, 1.0 / se, -(e0 - p[1]) / (se * z)],
                          [-1.0 / sn, 0.0, (n0 - p[0]) / (sn * z)], [0.0, 0.0, 1.0 / z]])
        return b_inv @ (r_cn.T @ self._k_canvas_inv)

    def _floor_level(self, r_cn, p):
        """The floor's mip level k, its canvas -> level-k texel map, and the NED (n, e) of the
        level's texel (0, 0) (texel (c, r) is at (n0 - r s 2^k, e0 + c s 2^k))."""
        fl = self._floor
        rows0, cols0 = fl.tile_px
        s = fl.texel_n_m
        axis = r_cn[2]                                    # optical axis in NED
        dist = -p[2] / max(axis[2], 0.2)
        centre = p[:2] + axis[:2] * dist if axis[2] > 0.2 else p[:2]
        # Shift by whole tiles so the view centre lies in the middle tile of the repeats
        # (texel column c of the infinite tiling is column c - kx cols0 of the array): the
        # texel coordinates stay small, and float32 exact enough, however far the camera is.
        col_inf = centre[1] / s + (cols0 - 1) / 2
        row_inf = (rows0 - 1) / 2 - centre[0] / s
        mid = (fl.repeats - 1) / 2
        kx = math.floor(col_inf / cols0 - mid)
        ky = math.floor(row_inf / rows0 - mid)
        e0 = (kx * cols0 - (cols0 - 1) / 2) * s
        n0 = ((rows0 - 1) / 2 - ky * rows0) * s
        k = fl.level_for(dist, self.camera.fx_px, self.scene.mip_bias)
        m = self._texel_map(r_cn, p, 0.0, n0, e0, s, s, 2.0 ** k)
        return k, m, n0, e0

    def _deck_polygon(self, r_cn, p, deck):
        """The deck top on the canvas (convex, near-clipped), or None when not seen from above."""
        height, c_n, c_e, half = deck
        if not p[2] < -height - 1e-6:
            return None
        top = _UNIT_SQUARE * half + (c_n - p[0], c_e - p[1], -height - p[2])
        cam = top @ r_cn.T
        if cam[:, 2].min() < NEAR_M:
            cam = _clip_polygon(cam, lambda c: c[2] - NEAR_M)
            if len(cam) < 3:
                return None
        px = self._project(cam)
        lo, hi = px.min(axis=0), px.max(axis=0)
        w, h = self.canvas_size
        if hi[0] < -2 or hi[1] < -2 or lo[0] > w + 1 or lo[1] > h + 1:
            return None
        return px if len(px) <= ND else _simplify_convex(px, ND)

    def _deck_level(self, r_cn, p, deck):
        """The deck's mip level k and its canvas -> level-k texel map (padded pyramid)."""
        height, c_n, c_e, half = deck
        surf = self._deck(half)
        dist = (-height - p[2]) / max(r_cn[2, 2], 0.2)
        k = surf.level_for(dist, self.camera.fx_px, self.scene.mip_bias)
        n0 = c_n + half - 0.5 * surf.texel_n_m          # level-0 texel (0, 0): the NW corner texel
        e0 = c_e - half + 0.5 * surf.texel_e_m
        # canvas -> level-k texel of the padded pyramid (level-0 texel c is 2**k c_k).
        n0, e0 = n0 + surf.pad_px * surf.texel_n_m, e0 - surf.pad_px * surf.texel_e_m
        return k, self._texel_map(r_cn, p, -height, n0, e0, surf.texel_n_m, surf.texel_e_m,
                                  2.0 ** k)

    def _side_lines(self, r_cn, p, deck):
        """Edge lines of the box's silhouette on the canvas, or None: the sides below the
        deck are seen only from outside the footprint."""
        height, c_n, c_e, half = deck
        if height <= 1e-6 or (abs(p[0] - c_n) < half and abs(p[1] - c_e) < half):
            return None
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
        if len(pts) < 3:
            return None
        hull = cv2.convexHull(self._project(np.array(pts)).astype(np.float32)).reshape(-1, 2)
        if len(hull) < 3:
            return None
        return _edge_lines(hull if len(hull) <= NS else _simplify_convex(hull, NS))

    def _project(self, pts_cam):
        return (pts_cam @ self.k_canvas.T)[:, :2] / pts_cam[:, 2:3]

    # ---- rendering --------------------------------------------------------------------
    def _atlas_for(self, half_m):
        """The atlas holding the floor, every deck seen so far and this one."""
        if half_m is not None and half_m not in self._atlas_decks:
            self._deck(half_m)
            try:
                self._atlas_decks.append(half_m)
                self._new_atlas()
            except ValueError:
                self._atlas_decks.pop()
                raise
        return self._atlas

    def _frame_params(self, p, q, t_s, platform):
        """Everything the kernels need about one pose: ``(P, DL, SL, atlas)``, or None when
        the camera is at or below the floor (it then sees only the background)."""
        p = np.asarray(p, dtype=float)
        if p[2] >= -1e-6:
            return None
        r_cn = self.r_camera_from_ned(q)
        deck = None
        if platform is not None:
            c_n, c_e = (float(v) for v in platform.centre_ned_m(t_s))
            deck = (float(platform.height_m(t_s)), c_n, c_e, float(platform.params.half_size_m))
        atlas = self._atlas_for(None if deck is None else deck[3])
        P = self._p_template.copy()
        P[P_BGX], P[P_BGY] = atlas.bg_xy
        P[P_SX], P[P_SY] = atlas.side_xy
        fx = self.scene.effects
        a_m, b_m = fx.shadow_semi_axes_m
        centre = np.asarray(fx.shadow_start_ned_m) + np.asarray(fx.shadow_velocity_ned_m_s) * t_s
        # The floor: level k, canvas -> level texel, wrapped on the (periodic) repeated tile.
        k, m, n0, e0 = self._floor_level(r_cn, p)
        fl = self._floor
        P[P_F:P_F + 9] = m.ravel()
        rows, cols = fl.levels[k].shape
        P[P_FH], P[P_FW] = rows, cols
        P[P_FX], P[P_FY] = atlas.floor_xy[k]
        step = fl.texel_n_m * 2.0 ** k
        P[P_SHF:P_SHF + 4] = (-step / a_m, (n0 - centre[0]) / a_m, step / b_m, (e0 - centre[1]) / b_m)
        # Rays that miss the planes: down component (of the unit ray) below HORIZON_EPS.
        hl = r_cn[:, 2] @ self._k_canvas_inv
        P[P_HL:P_HL + 3] = hl
        # Every ray hits the floor (the condition is convex: it holds if it holds at the
        # corners of the canvas box), and inside the repeated tile (a homography maps the
        # box, all in front, to a convex quadrilateral)?
        t = m @ self._canvas_box
        P[P_SIMPLE] = float(np.all(hl @ self._canvas_box > self._box_eps)
                            and np.all(t[2] > 0) and np.all((t[0] >= 0) & (t[0] <= (cols - 1) * t[2]))
                            and np.all((t[1] >= 0) & (t[1] <= (rows - 1) * t[2])))
        DL = _lines_vector(None, ND)
        SL = _lines_vector(None, NS)
        poly = self._deck_polygon(r_cn, p, deck) if deck is not None else None
        if poly is not None:
            surf = self._deck(deck[3])
            k, m = self._deck_level(r_cn, p, deck)
            P[P_D:P_D + 9] = m.ravel()
            rows, cols = surf.levels[k].shape
            P[P_DC0:P_DR1 + 1] = (0.0, cols - 1.0, 0.0, rows - 1.0)
            P[P_DX], P[P_DY] = atlas.deck_xy[deck[3]][k]
            height, c_n, c_e, half = deck
            # level-k padded texel (c, r) -> level-0 texel (2^k c - pad, 2^k r - pad).
            n0 = c_n + half - 0.5 * surf.texel_n_m + surf.pad_px * surf.texel_n_m
            e0 = c_e - half + 0.5 * surf.texel_e_m - surf.pad_px * surf.texel_e_m
            P[P_SHD:P_SHD + 4] = (-surf.texel_n_m * 2.0 ** k / a_m, (n0 - centre[0]) / a_m,
                                  surf.texel_e_m * 2.0 ** k / b_m, (e0 - centre[1]) / b_m)
            DL = _lines_vector(_edge_lines(poly), ND)
        if deck is not None:
            SL = _lines_vector(self._side_lines(r_cn, p, deck), NS)
        return P.astype(np.float32), DL, SL, atlas

    def _plain(self, params) -> np.ndarray:
        """The image without shadow or sensor effects (uint8, flat)."""
        w, h = self.camera.width_px, self.camera.height_px
        if params is None:
            return np.full(w * h, self.scene.background_grey, np.uint8)
        P, DL, SL, atlas = params
        mx, my, mixed = self._mx, self._my, self._mixed
        cls = self._cls
        _classify(cls, self._seg_u, self._seg_v, self._seg_r, DL, SL)
        self._cls_for = DL
        _map_kernel(mx, my, mixed, self._dx, self._dy, self._dinv, self._w64, P, DL, SL, cls,
                    self._seg_start, self._seg_len, 0, len(cls))
        img = cv2.remap(atlas.image, mx.reshape(h, w), my.reshape(h, w), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE).reshape(-1)
        _fix_edges(img, mixed, self._dx, self._dy, self._dinv, self._w64, P, DL, SL, atlas.image,
                   cls, self._seg_start, self._seg_len)
        return img

    def _finish(self, img, params, gain=1.0, beta=0.0, raw=None) -> np.ndarray:
        """Shadow (from the pose in ``params``), then contrast, brightness and noise
        (``raw``: one random byte a pixel, through :func:`_gauss`)."""
        shadow = params is not None and self.scene.effects.shadow_depth > 0.0
        if not (shadow or raw is not None or gain != 1.0 or beta != 0.0):
            return img
        if shadow:
            if self._cls_for is not params[1]:          # not classified by _plain for this pose
                _classify(self._cls, self._seg_u, self._seg_v, self._seg_r, params[1], params[2])
                self._cls_for = params[1]
            P, DL = params[0], params[1]
            _shadow_touch(self._touch, self._shadow_f, self._cls, self._shadow_u, self._shadow_v, P,
                          self._seg_len)
        else:
            P, DL = self._zero_params, self._no_lines
        nc = self._noise_poly if raw is not None else self._no_noise_poly
        if raw is None:
            raw = self._no_noise
        out = np.empty_like(img)
        _finish_kernel(out, img, self._dx, self._dy, self._dinv, self._w64, P, DL, gain, beta,
                       raw, nc, shadow, self._cls, self._touch, self._shadow_f, self._seg_start,
                       self._seg_len)
        return out

    def render(self, position_ned_m, q_body_to_ned, t_s: float, platform=None) -> np.ndarray:
        """The ideal image (shadow included, no sensor effects): uint8, height x width."""
        params = self._frame_params(position_ned_m, q_body_to_ned, t_s, platform)
        img = self._finish(self._plain(params), params)
        return img.reshape(self.camera.height_px, self.camera.width_px)

    def warm_up(self, position_ned_m, q_body_to_ned, t_s: float, platform=None) -> None:
        """Compile the render kernels at one pose (:mod:`firmware_sim.warmup`), noise
        and drift paths included, without touching what a capture changes: no
        random draw, no frame counter, no drift state."""
        params = self._frame_params(np.asarray(position_ned_m, dtype=float),
                                    np.asarray(q_body_to_ned, dtype=float), t_s, platform)
        img = self._plain(params)
        self._finish(img, params, 1.01, 0.5, np.zeros(img.size, np.uint8))
        self._finish(img, params)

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
            acc = np.zeros(self.camera.width_px * self.camera.height_px, np.float32)
            for i in range(fx.blur_samples):
                tau = fx.exposure_s * (i + 0.5) / fx.blur_samples
                acc += self._plain(self._frame_params(p - v * tau, integrate(q, om, -tau),
                                                      t_end_s - tau, platform))
            img = cv2.convertScaleAbs(acc, alpha=1.0 / fx.blur_samples).reshape(-1)
            params = self._frame_params(p - v * (t_end_s - t_mid), integrate(q, om, t_mid - t_end_s),
                                        t_mid, platform)
        else:
            params = self._frame_params(p, q, t_mid, platform)
            img = self._plain(params)
        gain, offset = self.drift
        raw = None
        if fx.noise_sigma_grey > 0.0:
            # Raw 64-bit words of the generator's stream, as bytes (5x faster than .bytes()).
            raw = self.rng.bit_generator.random_raw((img.size + 7) // 8).view(np.uint8)[:img.size]
        img = self._finish(img, params, gain, 128.0 * (1.0 - gain) + offset, raw)
        self.counters["captured"] += 1
        return Frame(img.reshape(self.camera.height_px, self.camera.width_px), float(t_mid), seq)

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
