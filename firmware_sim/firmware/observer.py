"""Attitude observer selection: one interface over the two filters.

``observer.step(state, gyro_rad_s, accel_m_s2, mag, dt) -> state`` is pure:
the firmware (or the offline replay) owns the :class:`ObserverState`.
The magnetometer may be in any unit as long as ``mag_ref_ned`` is in the same.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flightmath.params import spec
from flightmath.quaternion import identity

from .observer_conditioned import conditioned_step, horizontal_reference
from .observer_standard import standard_step


@dataclass(frozen=True)
class ConditionedGains:
    """Thesis 5.2.2 values."""
    k1: float = spec(1.0, gt=0.0, le=100.0, unit="rad/s")
    k2: float = spec(0.5, ge=0.0, le=100.0, unit="rad/s")
    k3: float = spec(1.0 / 32.0, ge=0.0, le=10.0, unit="rad/s^2")
    k4: float = spec(0.5 / 32.0, ge=0.0, le=10.0, unit="rad/s^2")
    kb: float = spec(32.0, gt=0.0, le=1000.0, unit="1/s")
    delta: float = spec(0.02, gt=0.0, le=1.0, unit="rad/s", doc="bias saturation radius")


@dataclass(frozen=True)
class StandardGains:
    """Thesis 5.2.2 values."""
    k1: float = spec(6.0, gt=0.0, le=100.0, unit="rad/s", doc="accelerometer")
    k2: float = spec(1.5, ge=0.0, le=100.0, unit="rad/s", doc="magnetometer")
    ki: float = spec(0.03125, ge=0.0, le=10.0, unit="1/s", doc="bias integral")


@dataclass(frozen=True)
class ObserverParams:
    kind: str = spec("conditioned", choices=("conditioned", "standard"))
    conditioned: ConditionedGains = ConditionedGains()
    standard: StandardGains = StandardGains()


@dataclass(frozen=True)
class ObserverState:
    q: np.ndarray = field(default_factory=identity)       # body -> NED
    bias_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))


class Observer:
    """A configured filter; holds gains and references, never the state."""

    def __init__(self, params: ObserverParams, mag_ref_ned):
        self.params = params
        self.kind = params.kind
        m = np.asarray(mag_ref_ned, dtype=float)
        if m.shape != (3,) or not np.all(np.isfinite(m)):
            raise ValueError(f"mag_ref_ned must be 3 finite numbers, got {mag_ref_ned!r}")
        horizontal = np.hypot(m[0], m[1])
        if horizontal < 1e-6 * max(np.linalg.norm(m), 1e-30):
            raise ValueError("mag_ref_ned has no horizontal part: it cannot give a heading")
        self._v_ref = horizontal_reference(m)
        self._m_unit = m / np.linalg.norm(m)
        c, s = params.conditioned, params.standard
        self._cg = (c.k1, c.k2, c.k3, c.k4, c.kb, c.delta)
        self._sg = (s.k1, s.k2, s.ki)

    def step(self, state: ObserverState, gyro_rad_s, accel_m_s2, mag, dt: float) -> ObserverState:
        g = np.asarray(gyro_rad_s, dtype=float)
        a = np.asarray(accel_m_s2, dtype=float)
        m = np.asarray(mag, dtype=float)
        if self.kind == "conditioned":
            q, b = conditioned_step(state.q, state.bias_rad_s, g, a, m, self._v_ref, dt, *self._cg)
        else:
            q, b = standard_step(state.q, state.bias_rad_s, g, a, m, self._m_unit, dt, *self._sg)
        return ObserverState(q, b)
