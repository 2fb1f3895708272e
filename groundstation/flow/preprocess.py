"""Frame preprocessing before tracking (thesis 2.3.4): grayscale, slight blur, equalisation.

Order: grayscale -> measure brightness and texture on the *raw* grayscale -> blur (the
thesis's "slight defocus", a low-pass against aliasing and sensor noise) -> histogram
equalisation (global, ~0.2 ms at 640 x 480) or CLAHE (local, ~1.3 ms; better under uneven
light, opt-in).  Texture is measured before equalisation on purpose: equalising a bland,
slightly noisy floor stretches the noise to full contrast, and LK would happily "track" it.

Texture strength: the mean absolute intensity difference between neighbouring pixels of the
image averaged down 4 x 4 (grey levels; two exact 2 x 2 box halvings, ~0.02 ms), so pixel noise
averages away (by 4x) while real texture at the scale LK uses stays.  A uniform or smoothly
shaded floor scores near 0 (sensor noise of 4 grey levels: about 1.2).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

EQUALISATIONS = ("hist", "clahe", "none")


@dataclass(frozen=True)
class Prepared:
    """A preprocessed frame: ``image`` (uint8 gray, ready for LK), the raw frame's mean
    brightness (grey levels) and texture strength (see the module docstring)."""
    image: np.ndarray
    brightness: float
    texture: float


def to_gray(frame: np.ndarray) -> np.ndarray:
    """uint8 grayscale of a gray (H, W) or BGR/BGRA (H, W, 3|4) frame; uint16 scaled down."""
    a = np.asarray(frame)
    if a.dtype == np.uint16:
        a = (a >> 8).astype(np.uint8)
    elif a.dtype != np.uint8:
        raise ValueError(f"frame must be uint8 or uint16, got {a.dtype}")
    if a.ndim == 2:
        return a
    if a.ndim == 3 and a.shape[2] == 1:
        return a[:, :, 0]
    if a.ndim == 3 and a.shape[2] == 3:
        return cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)
    if a.ndim == 3 and a.shape[2] == 4:
        return cv2.cvtColor(a, cv2.COLOR_BGRA2GRAY)
    raise ValueError(f"frame must be (H, W) or (H, W, 1|3|4), got shape {a.shape}")


def texture_strength(gray: np.ndarray) -> float:
    small = gray
    for _ in range(2):
        h, w = small.shape
        if h < 4 or w < 4:
            break
        # INTER_LINEAR at exactly half size is the 2 x 2 box average (and ~10x cheaper than
        # INTER_AREA at a quarter).
        small = cv2.resize(small[:h - h % 2, :w - w % 2], (w // 2, h // 2),
                           interpolation=cv2.INTER_LINEAR)
    gx = cv2.absdiff(small[:, 1:], small[:, :-1])
    gy = cv2.absdiff(small[1:, :], small[:-1, :])
    return 0.5 * (cv2.mean(gx)[0] + cv2.mean(gy)[0])


class Preprocessor:
    def __init__(self, equalisation: str = "hist", blur_ksize: int = 3,
                 clahe_clip: float = 2.0, clahe_tiles: int = 8):
        if equalisation not in EQUALISATIONS:
            raise ValueError(f"equalisation must be one of {EQUALISATIONS}, got {equalisation!r}")
        if blur_ksize and blur_ksize % 2 == 0:
            raise ValueError(f"blur_ksize must be odd or 0, got {blur_ksize}")
        self.equalisation = equalisation
        self.blur_ksize = int(blur_ksize)
        self._clahe = (cv2.createCLAHE(clahe_clip, (clahe_tiles, clahe_tiles))
                       if equalisation == "clahe" else None)

    def __call__(self, frame: np.ndarray) -> Prepared:
        gray = to_gray(frame)
        brightness = float(cv2.mean(gray)[0])
        texture = texture_strength(gray)
        img = gray
        if self.blur_ksize > 1:
            img = cv2.GaussianBlur(img, (self.blur_ksize, self.blur_ksize), 0)
        if self.equalisation == "hist":
            img = cv2.equalizeHist(img)
        elif self.equalisation == "clahe":
            img = self._clahe.apply(img)
        return Prepared(img, brightness, texture)
