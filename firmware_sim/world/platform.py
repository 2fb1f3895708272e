"""The moving landing platform: a square deck whose top moves with time.

The same motion feeds the contact model (physics), the sonar (what is below)
and, later, the camera renderer, so all three agree.  Heights are above the
floor (metres, up); the physics works in NED, where the deck top is at
``z = -height``.

Motions (thesis 5.1.2): ``static``; ``sine`` (thesis simulation 2:
``z_G = 0.1 sin(0.6 pi t)``); ``sum_of_sines`` with seeded random frequencies,
amplitudes and phases; ``horizontal``: constant horizontal velocity.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flightmath.params import ConfigError, spec

from .dynamics import N_PLAT, PLAT_HALF, PLAT_VX, PLAT_VY, PLAT_VZ, PLAT_X, PLAT_Y, PLAT_Z


@dataclass(frozen=True)
class PlatformParams:
    motion: str = spec("static", choices=("static", "sine", "sum_of_sines", "horizontal"))
    base_height_m: float = spec(0.30, ge=0.0, le=20.0, unit="m", doc="deck top above the floor")
    half_size_m: float = spec(0.60, gt=0.0, le=50.0, unit="m", doc="1.2 m square (thesis 5.2.3)")
    centre_ned_m: tuple[float, ...] = spec((0.0, 0.0), length=2, ge=-1e4, le=1e4, unit="m")
    amplitude_m: float = spec(0.10, ge=0.0, le=5.0, unit="m", doc="sine")
    frequency_hz: float = spec(0.30, ge=0.0, le=20.0, unit="Hz", doc="sine: 0.6 pi rad/s = 0.3 Hz")
    n_sines: int = spec(4, ge=1, le=32, doc="sum_of_sines")
    max_amplitude_m: float = spec(0.05, ge=0.0, le=5.0, unit="m", doc="sum_of_sines, each term")
    max_frequency_hz: float = spec(0.5, gt=0.0, le=20.0, unit="Hz", doc="sum_of_sines")
    seed: int = spec(0, ge=0, doc="sum_of_sines")
    velocity_ned_m_s: tuple[float, ...] = spec((0.2, 0.0), length=2, ge=-50.0, le=50.0,
                                               unit="m/s", doc="horizontal")

    def __post_init__(self):
        if self.motion == "sine" and self.amplitude_m > self.base_height_m:
            raise ConfigError("", "amplitude_m", "the deck would pass through the floor "
                              f"(amplitude {self.amplitude_m} > base_height_m {self.base_height_m})")
        if self.motion == "sum_of_sines" and self.n_sines * self.max_amplitude_m > self.base_height_m:
            raise ConfigError("", "max_amplitude_m", "n_sines x max_amplitude_m exceeds "
                              "base_height_m: the deck could pass through the floor")


class Platform:
    """Evaluates the deck's pose at any time, vectorised over a time array."""

    def __init__(self, params: PlatformParams):
        self.params = params
        p = params
        if p.motion == "sum_of_sines":
            rng = np.random.default_rng(p.seed)
            self._amp = rng.uniform(0.2, 1.0, p.n_sines) * p.max_amplitude_m
            self._omega = 2 * np.pi * rng.uniform(0.05, 1.0, p.n_sines) * p.max_frequency_hz
            self._phase = rng.uniform(0, 2 * np.pi, p.n_sines)
        elif p.motion == "sine":
            self._amp = np.array([p.amplitude_m])
            self._omega = np.array([2 * np.pi * p.frequency_hz])
            self._phase = np.zeros(1)
        else:
            self._amp = self._omega = self._phase = np.zeros(0)
        self._static_row = None
        if p.motion == "static":
            row = np.zeros(N_PLAT)
            row[PLAT_Z], row[PLAT_HALF] = -p.base_height_m, p.half_size_m
            row[PLAT_X], row[PLAT_Y] = p.centre_ned_m
            self._static_row = row
            self._static_rows = row[None, :]

    def height_m(self, t_s):
        """Deck top above the floor, metres."""
        t = np.asarray(t_s, dtype=float)
        arg = np.multiply.outer(t, self._omega) + self._phase
        return self.params.base_height_m + (np.sin(arg) * self._amp).sum(axis=-1)

    def climb_rate_m_s(self, t_s):
        t = np.asarray(t_s, dtype=float)
        arg = np.multiply.outer(t, self._omega) + self._phase
        return (np.cos(arg) * (self._amp * self._omega)).sum(axis=-1)

    def centre_ned_m(self, t_s):
        t = np.asarray(t_s, dtype=float)
        c = np.asarray(self.params.centre_ned_m)
        if self.params.motion != "horizontal":
            return np.broadcast_to(c, t.shape + (2,)).copy()
        return c + np.multiply.outer(t, np.asarray(self.params.velocity_ned_m_s))

    def velocity_ned_m_s(self, t_s):
        """Deck velocity in NED (north, east, down)."""
        t = np.asarray(t_s, dtype=float)
        out = np.zeros(t.shape + (3,))
        if self.params.motion == "horizontal":
            out[..., :2] = self.params.velocity_ned_m_s
        out[..., 2] = -self.climb_rate_m_s(t)
        return out

    def rows(self, t_s) -> np.ndarray:
        """The kernel's platform rows (see dynamics.PLAT_*) at times ``t_s``."""
        t = np.asarray(t_s, dtype=float)
        if self._static_row is not None:  # the common case: nothing moves
            if self._static_rows.shape[0] != t.size:
                self._static_rows = np.ascontiguousarray(
                    np.broadcast_to(self._static_row, (t.size, N_PLAT)))
            return self._static_rows
        out = np.empty((t.size, N_PLAT))
        p = self.params
        if self._amp.size:
            arg = np.multiply.outer(t, self._omega) + self._phase
            out[:, PLAT_Z] = -(p.base_height_m + np.sin(arg) @ self._amp)
            out[:, PLAT_VZ] = -(np.cos(arg) @ (self._amp * self._omega))
        else:
            out[:, PLAT_Z] = -p.base_height_m
            out[:, PLAT_VZ] = 0.0
        out[:, PLAT_X], out[:, PLAT_Y] = p.centre_ned_m
        out[:, PLAT_VX] = out[:, PLAT_VY] = 0.0
        if p.motion == "horizontal":
            out[:, PLAT_X] += t * p.velocity_ned_m_s[0]
            out[:, PLAT_Y] += t * p.velocity_ned_m_s[1]
            out[:, PLAT_VX], out[:, PLAT_VY] = p.velocity_ned_m_s
        out[:, PLAT_HALF] = p.half_size_m
        return out
