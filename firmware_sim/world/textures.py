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
    white = rng.standard_normal(shape).astype(np.float32)
    spec = sfft.rfft2(white, workers=1)
    ky = np.fft.fftfreq(rows)[:, None]
    kx = np.fft.rfftfreq(cols)[None, :]
    k = np.hypot(ky, kx)
    k[0, 0] = 1.0
    k_lo, k_hi = 1.0 / lam_max_px, 1.0 / lam_min_px
    octave = np.log2(k)

    def ramp(x):  # 0 below -0.5, 1 above +0.5 (in octaves), raised cosine between
        return 0.5 - 0.5 * np.cos(np.pi * np.clip(x + 0.5, 0.0, 1.0))
    gain = ramp(octave - np.log2(k_lo)) * ramp(np.log2(k_hi) - octave) * k ** -slope
    gain[0, 0] = 0.0
    field = sfft.irfft2(spec * gain.astype(np.float32), s=shape, workers=1)
    std = float(field.std())
    return (field - field.mean()) / (std if std > 0 else 1.0)


@functools.lru_cache(maxsize=8)
def procedural_floor(seed: int, size_px: int, texel_m: float, feature_min_m: float,
                     feature_max_m: float) -> np.ndarray:
    """A seamless square floor tile, ``size_px`` texels of ``texel_m`` metres."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xF100]))
    lo, hi = feature_min_m / texel_m, feature_max_m / texel_m
    pink = band_noise(rng, (size_px, size_px), lo, hi, slope=1.0)
    edges = np.tanh(2.5 * band_noise(rng, (size_px, size_px), 2.0 * lo, 0.25 * hi, slope=0.5))
    grey = 128.0 + 32.0 * pink + 28.0 * edges
    out = np.clip(np.rint(grey), 0, 255).astype(np.uint8)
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
    paint = np.where(field < lo, DECK_PAINT_GREY[2],
                     np.where(field < hi, DECK_PAINT_GREY[1], DECK_PAINT_GREY[0]))
    out = cv2.GaussianBlur(paint.astype(np.uint8), (0, 0), 0.7)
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


def mip_pyramid(img: np.ndarray, max_levels: int, *, periodic: bool,
                min_size_px: int = 8) -> list[np.ndarray]:
    """``[img, pyrDown(img), ...]``, at most ``max_levels`` long.

    Stops before a level would be smaller than ``min_size_px``; for a
    ``periodic`` tile also before a level whose parent has an odd size, so the
    tile stays a whole number of texels at every level.
    """
    import cv2
    levels = [np.ascontiguousarray(img)]
    while len(levels) < max_levels:
        rows, cols = levels[-1].shape[:2]
        if min(rows, cols) // 2 < min_size_px or (periodic and (rows % 2 or cols % 2)):
            break
        top = levels[-1]
        levels.append(cv2.pyrDown(top))
    return levels
