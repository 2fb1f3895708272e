"""Textures for the camera renderer: seeded procedural patterns and image files.

Layout.  A texture is an 8-bit grayscale array laid out *as seen from above
with north up*: image row index grows southward, column index grows eastward.
Its physical scale is a number of metres per texel, given by the caller.

Procedural patterns are band-limited noise made in the Fourier domain, so
their physical feature sizes are known (``feature_min_m`` .. ``feature_max_m``,
as wavelengths) and they tile seamlessly (the FFT makes them periodic):

* the floor: pink (1/f) noise plus a sharpened copy of a second octave band,
  grey levels 128 +- ~45: blobs and edges at every scale in the band;
* the deck: "painted in shades of white, gray and black" (thesis 5.2.3): a
  band-limited noise field cut at its terciles into three paint levels, then
  softened by one texel so its edges are not aliased.

A mip pyramid (:func:`mip_pyramid`) halves the resolution per level with
``cv2.pyrDown``; level-k texel ``c_k`` sits at level-0 texel ``2**k * c_k``
(pyrDown centres output pixel i on input pixel 2i).
"""
from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

DECK_PAINT_GREY = (235, 128, 20)        # white, gray, black


def band_noise(rng: np.random.Generator, shape: tuple[int, int], lam_min_px: float,
               lam_max_px: float, slope: float = 1.0) -> np.ndarray:
    """Zero-mean, unit-std periodic noise with wavelengths in [lam_min, lam_max] px.

    The amplitude spectrum goes as ``|k|**-slope`` inside the band (slope 1:
    pink), with raised-cosine roll-offs an octave wide at both ends.
    """
    import scipy.fft as sfft
    rows, cols = shape
    # Memory: one float32 image and its complex64 half-spectrum at a time (for the 2048 px
    # floor, ~33 MB), the spectral gain made in blocks of rows; every step is elementwise
    # or the same transform as ``irfft2`` (its inverse c2c over axis 0, then c2r over
    # axis 1, then the 1/N scale), so the field is bit for bit what the plain
    # ``irfft2(rfft2(white) * gain)`` gives (checked for 2048, 1204, 600, 417, 300 px and
    # 100 x 130: the scale is the same float32 multiply pocketfft makes).
    block = max(1, (1 << 18) // max(cols, 1))          # rows per block (~2 MB of float64)
    white = np.empty(shape, np.float32)
    for r0 in range(0, rows, block):     # the same stream as one float64 draw, in blocks
        white[r0:r0 + block] = rng.standard_normal((min(block, rows - r0), cols))
    spec = sfft.rfft2(white, workers=1)
    del white
    ky_all = np.fft.fftfreq(rows)
    kx = np.fft.rfftfreq(cols)[None, :]
    k_lo, k_hi = 1.0 / lam_max_px, 1.0 / lam_min_px

    def ramp(x):  # 0 below -0.5, 1 above +0.5 (in octaves), raised cosine between
        return 0.5 - 0.5 * np.cos(np.pi * np.clip(x + 0.5, 0.0, 1.0))
    for r0 in range(0, rows, block):
        k = np.hypot(ky_all[r0:r0 + block, None], kx)
        if r0 == 0:
            k[0, 0] = 1.0
        octave = np.log2(k)
        gain = ramp(octave - np.log2(k_lo)) * ramp(np.log2(k_hi) - octave) * k ** -slope
        if r0 == 0:
            gain[0, 0] = 0.0
        spec[r0:r0 + block] *= gain.astype(np.float32)
    del k, octave, gain
    spec = sfft.ifft(spec, axis=0, norm="forward", overwrite_x=True, workers=1)
    field = sfft.irfft(spec, n=cols, axis=1, norm="forward", workers=1)
    del spec
    field *= np.float32(1.0 / (rows * cols))
    std = float(field.std())
    field -= field.mean()
    field /= std if std > 0 else 1.0
    return field


@functools.lru_cache(maxsize=8)
def procedural_floor(seed: int, size_px: int, texel_m: float, feature_min_m: float,
                     feature_max_m: float) -> np.ndarray:
    """A seamless square floor tile, ``size_px`` texels of ``texel_m`` metres."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xF100]))
    lo, hi = feature_min_m / texel_m, feature_max_m / texel_m
    # grey = 128 + 32 pink + 28 tanh(2.5 edges), in place (float32, as the plain
    # expression would be): two float32 images live at a time.
    grey = band_noise(rng, (size_px, size_px), lo, hi, slope=1.0)
    grey *= 32.0
    grey += 128.0
    edges = band_noise(rng, (size_px, size_px), 2.0 * lo, 0.25 * hi, slope=0.5)
    edges *= 2.5
    np.tanh(edges, out=edges)
    edges *= 28.0
    grey += edges
    del edges
    np.rint(grey, out=grey)
    np.clip(grey, 0, 255, out=grey)
    out = grey.astype(np.uint8)
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=8)
def procedural_deck(seed: int, size_px: int, feature_min_m: float, feature_max_m: float,
                    deck_size_m: float) -> np.ndarray:
    """A square deck texture in three paint levels (white, gray, black)."""
    import cv2
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xDEC]))
    texel_m = deck_size_m / size_px
    field = band_noise(rng, (size_px, size_px), feature_min_m / texel_m,
                       feature_max_m / texel_m, slope=0.5)
    lo, hi = np.quantile(field, [1 / 3, 2 / 3])
    paint = np.full(field.shape, DECK_PAINT_GREY[0], np.uint8)
    paint[field < hi] = DECK_PAINT_GREY[1]
    paint[field < lo] = DECK_PAINT_GREY[2]
    del field
    out = cv2.GaussianBlur(paint, (0, 0), 0.7)
    out.setflags(write=False)
    return out


def load_image(path: str | Path) -> np.ndarray:
    """An image file as 8-bit grayscale; errors name the file."""
    import cv2
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"texture image not found: {p}")
    img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError(f"texture image {p} could not be decoded by OpenCV")
    if min(img.shape) < 2:
        raise ValueError(f"texture image {p} is too small ({img.shape[1]}x{img.shape[0]})")
    return img


def mip_shapes(shape: tuple[int, int], max_levels: int, *, periodic: bool,
               min_size_px: int = 8) -> list[tuple[int, int]]:
    """The (rows, cols) of each level :func:`mip_pyramid` makes from an image of ``shape``
    (``cv2.pyrDown`` halves rounding up)."""
    shapes = [tuple(int(n) for n in shape[:2])]
    while len(shapes) < max_levels:
        rows, cols = shapes[-1]
        if min(rows, cols) // 2 < min_size_px or (periodic and (rows % 2 or cols % 2)):
            break
        shapes.append(((rows + 1) // 2, (cols + 1) // 2))
    return shapes


def mip_pyramid(img: np.ndarray, max_levels: int, *, periodic: bool,
                min_size_px: int = 8, out: list[np.ndarray] | None = None) -> list[np.ndarray]:
    """``[img, pyrDown(img), ...]``, at most ``max_levels`` long.

    Stops before a level would be smaller than ``min_size_px``; for a
    ``periodic`` tile also before a level whose parent has an odd size, so the
    tile stays a whole number of texels at every level (:func:`mip_shapes`).
    ``out``: writable arrays of those shapes (e.g. views of an atlas; ``out[0]`` may be
    ``img`` itself) to build the levels in, one at a time; they are returned.
    """
    import cv2
    shapes = mip_shapes(img.shape, max_levels, periodic=periodic, min_size_px=min_size_px)
    if out is None:
        levels = [np.ascontiguousarray(img)]
        for _ in shapes[1:]:
            levels.append(cv2.pyrDown(levels[-1]))
        return levels
    if len(out) != len(shapes) or any(o.shape[:2] != s for o, s in zip(out, shapes)):
        raise ValueError(f"mip_pyramid: out must have the shapes {shapes}")
    if out[0] is not img:
        out[0][...] = img
    for k in range(1, len(shapes)):
        out[k][...] = cv2.pyrDown(out[k - 1])
    return list(out)
