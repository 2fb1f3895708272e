"""Attitude observer selection: one interface over the filters.

``observer.step(state, gyro_rad_s, accel_m_s2, mag, dt) -> state`` is pure for
``conditioned``, ``standard`` and ``robust``: the firmware (or the offline
replay) owns the :class:`ObserverState`.  ``vqf`` (the reference estimator,
Laidig & Seel 2023, from the ``vqf`` package) is a stateful C++ object; the
:class:`Observer` holds it, and a state whose ``q`` is not the one it last
returned (a fresh :class:`ObserverState`, a reset) restarts it.
The magnetometer may be in any unit as long as ``mag_ref_ned`` is in the same.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flightmath.params import spec
from flightmath.quaternion import identity

from .observer_conditioned import conditioned_step, horizontal_reference
from .observer_robust import AUX_LEN, P_LEN, initial_aux, robust_step
from .observer_standard import standard_step

KINDS = ("conditioned", "standard", "robust", "vqf")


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
class RobustGains:
    """observer_robust.py; time constants after VQF's defaults (Laidig & Seel 2023, table 1)."""
    tau_acc: float = spec(3.0, gt=0.0, le=100.0, unit="s",
                          doc="inertial-frame low pass of the specific force")
    tau_mag: float = spec(9.0, gt=0.0, le=1000.0, unit="s", doc="heading correction")
    tau_bias: float = spec(30.0, gt=0.0, le=10000.0, unit="s", doc="bias from the corrections, in motion")
    bias_clip: float = spec(0.035, gt=0.0, le=1.0, unit="rad/s", doc="|b| bound (2 deg/s)")
    rest_gyro_th: float = spec(0.035, gt=0.0, le=1.0, unit="rad/s", doc="rest: gyro deviation (2 deg/s)")
    rest_acc_th: float = spec(0.5, gt=0.0, le=10.0, unit="m/s^2", doc="rest: accelerometer deviation")
    rest_min_s: float = spec(1.5, gt=0.0, le=60.0, unit="s", doc="rest must last this long")
    tau_rest: float = spec(1.0, gt=0.0, le=100.0, unit="s", doc="bias time constant at rest")
    tau_rest_lp: float = spec(0.5, gt=0.0, le=10.0, unit="s", doc="rest detector low pass")
    mag_norm_tol: float = spec(0.2, gt=0.0, le=10.0, doc="field disturbed if | |m|/|m_ref| - 1 | exceeds")
    mag_dip_tol: float = spec(0.1745, gt=0.0, le=3.2, unit="rad",
                              doc="field disturbed if the dip is off by (10 deg)")
    mag_settle_s: float = spec(0.5, ge=0.0, le=60.0, unit="s", doc="undisturbed this long before trusted")
    mag_ref_tau: float = spec(20.0, gt=0.0, le=10000.0, unit="s", doc="reference norm/dip follow the field")
    mag_new_s: float = spec(20.0, gt=0.0, le=10000.0, unit="s", doc="a steady new field is accepted after")
    bias_max_rate: float = spec(0.35, gt=0.0, le=100.0, unit="rad/s",
                                doc="bias learnt from corrections only below this rate (scale errors)")
    mag_new_min_gyro: float = spec(0.35, ge=0.0, le=10.0, unit="rad/s", doc="...counting only while turning")


@dataclass(frozen=True)
class VqfGains:
    """The reference filter's two main time constants (the package's defaults)."""
    tau_acc: float = spec(3.0, gt=0.0, le=100.0, unit="s")
    tau_mag: float = spec(9.0, gt=0.0, le=1000.0, unit="s")


@dataclass(frozen=True)
class ObserverParams:
    kind: str = spec("conditioned", choices=KINDS)
    conditioned: ConditionedGains = ConditionedGains()
    standard: StandardGains = StandardGains()
    robust: RobustGains = RobustGains()
    vqf: VqfGains = VqfGains()


@dataclass(frozen=True)
class ObserverState:
    q: np.ndarray = field(default_factory=identity)       # body -> NED
    bias_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    aux: np.ndarray = field(default_factory=initial_aux)  # robust filter's internals

    @classmethod
    def _make(cls, q, bias_rad_s, aux):
        """What ``step`` returns, built without the frozen dataclass's ``__init__``:
        that costs ~1.4 us (one ``object.__setattr__`` per field), a quarter of the
        firmware's per-update budget; the fields, equality and immutability are the same."""
        obj = object.__new__(cls)
        obj.__dict__.update(q=q, bias_rad_s=bias_rad_s, aux=aux)
        return obj


# VQF's earth frame is ENU (x east, y north, z up); ours is NED.
_Q_NED_ENU = np.array([0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0])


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
        self._m_ref = m.copy()
        c, s = params.conditioned, params.standard
        self._cg = (c.k1, c.k2, c.k3, c.k4, c.kb, c.delta)
        self._sg = (s.k1, s.k2, s.ki)
        r = params.robust
        self._rp = np.array([r.tau_acc, r.tau_mag, r.tau_bias, r.bias_clip, r.rest_gyro_th,
                             r.rest_acc_th, r.rest_min_s, r.tau_rest, r.tau_rest_lp, r.mag_norm_tol,
                             r.mag_dip_tol, r.mag_settle_s, r.mag_ref_tau, r.mag_new_s,
                             r.mag_new_min_gyro, r.bias_max_rate, *m, *self._v_ref], dtype=float)
        assert self._rp.shape == (P_LEN,)
        # VQF aligns the heading with the field's horizontal part (magnetic north); the
        # other observers align it with v_I, i.e. they include the declination.
        decl = math.atan2(m[1], m[0])
        self._q_decl = np.array([math.cos(0.5 * decl), 0.0, 0.0, math.sin(0.5 * decl)])
        self._vqf = None
        self._vqf_last_q = None

    def step(self, state: ObserverState, gyro_rad_s, accel_m_s2, mag, dt: float) -> ObserverState:
        g = np.asarray(gyro_rad_s, dtype=float)
        a = np.asarray(accel_m_s2, dtype=float)
        m = np.asarray(mag, dtype=float)
        kind = self.kind
        if kind == "conditioned":
            q, b = conditioned_step(state.q, state.bias_rad_s, g, a, m, self._v_ref, dt, *self._cg)
        elif kind == "robust":
            aux = state.aux
            if aux.shape != (AUX_LEN,):
                aux = initial_aux()
            q, b, aux = robust_step(state.q, state.bias_rad_s, aux, g, a, m, dt, self._rp)
            return ObserverState._make(q, b, aux)
        elif kind == "vqf":
            return self._vqf_step(state, g, a, m, dt)
        else:
            q, b = standard_step(state.q, state.bias_rad_s, g, a, m, self._m_unit, dt, *self._sg)
        return ObserverState._make(q, b, state.aux)

    def _vqf_step(self, state, g, a, m, dt):
        """The reference filter.  Its sample time is fixed at the first step (VQF's
        coefficients depend on it); it starts from its own first samples, not from
        ``state.q``.  Same body frame as ours (any right-handed frame, specific force)."""
        from flightmath.quaternion import mul

        if self._vqf is None or self._vqf_last_q is None or not np.array_equal(state.q, self._vqf_last_q):
            import vqf

            v = self.params.vqf
            self._vqf = vqf.VQF(float(dt), tauAcc=v.tau_acc, tauMag=v.tau_mag)
        f = self._vqf
        f.update(np.ascontiguousarray(g), np.ascontiguousarray(a), np.ascontiguousarray(m))
        q = mul(self._q_decl, mul(_Q_NED_ENU, f.getQuat9D()))
        self._vqf_last_q = q
        return ObserverState._make(q, np.asarray(f.getBiasEstimate()[0], dtype=float), state.aux)
