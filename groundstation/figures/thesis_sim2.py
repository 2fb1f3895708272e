"""Thesis simulation 2 (5.1.2, figures 5.5-5.7): the landing law on ideal flow.

The vertical channel of (4.28), ``m v_z' = m g - u_z``, under (4.30)
``u_z = m k (w_z - w*) + m g`` with the ideal flow ``w_z = (v_z - v_Gz)/h``,
``h`` the height above the platform, for three platform motions: still,
``z_G = 0.1 sin(0.6 pi t)``, and a seeded sum of sines.  k = 15 as in the
thesis; the thesis does not give w* or h0, so they are options.

Integrated with scipy's ``solve_ivp`` (the law is continuous here, as in the
thesis's simulation), until the gear (``touchdown_m`` above the deck) meets it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from flightmath.vehicle import GRAVITY_M_S2 as G


@dataclass(frozen=True)
class Motion:
    name: str
    title: str
    amplitudes_m: tuple[float, ...]
    omegas_rad_s: tuple[float, ...]
    phases_rad: tuple[float, ...]

    def z(self, t):  # platform top height above its mean (up), metres
        return sum(a * np.sin(w * t + p) for a, w, p in zip(self.amplitudes_m, self.omegas_rad_s,
                                                            self.phases_rad))

    def v(self, t):  # its climb rate
        return sum(a * w * np.cos(w * t + p) for a, w, p in zip(self.amplitudes_m, self.omegas_rad_s,
                                                                self.phases_rad))


def motions(seed: int = 0) -> list[Motion]:
    rng = np.random.default_rng(seed)
    n = 5
    return [
        Motion("still", "Figure 5.5: landing on a still platform", (), (), ()),
        Motion("sine", "Figure 5.6: platform z_G = 0.1 sin(0.6 pi t)", (0.1,), (0.6 * math.pi,), (0.0,)),
        Motion("sum_of_sines", f"Figure 5.7: platform moving as a sum of {n} sines (seed {seed})",
               tuple(rng.uniform(0.01, 0.04, n)), tuple(2 * math.pi * rng.uniform(0.05, 0.6, n)),
               tuple(rng.uniform(0, 2 * math.pi, n))),
    ]


def simulate(motion: Motion, *, k: float = 15.0, w_star: float = 0.2, h0: float = 1.5,
             mass_kg: float = 1.23, t_end: float = 30.0, touchdown_m: float = 0.02):
    """Returns t, vehicle height, platform height, h, w_z, u_z and the touchdown record."""
    def rhs(t, y):
        z_up, v_up = y                       # vehicle height above the mean deck, climb rate
        h = z_up - motion.z(t)
        wz = -(v_up - motion.v(t)) / h       # NED: descending relative to the deck is w_z > 0
        u_z = mass_kg * k * (wz - w_star) + mass_kg * G
        return [v_up, (u_z - mass_kg * G) / mass_kg]

    def touch(t, y):
        return y[0] - motion.z(t) - touchdown_m
    touch.terminal, touch.direction = True, -1
    sol = solve_ivp(rhs, (0.0, t_end), [h0 + motion.z(0.0), motion.v(0.0)], events=touch,
                    max_step=0.01, rtol=1e-8, atol=1e-10)
    t = sol.t
    z_up, v_up = sol.y
    deck = motion.z(t) if motion.amplitudes_m else np.zeros_like(t)
    h = z_up - deck
    wz = -(v_up - (motion.v(t) if motion.amplitudes_m else 0.0)) / h
    u_z = mass_kg * k * (wz - w_star) + mass_kg * G
    touchdown = None
    if sol.t_events[0].size:
        tt = sol.t_events[0][0]
        rel = sol.y_events[0][0][1] - motion.v(tt)
        touchdown = {"t_s": float(tt), "rel_speed_m_s": float(-rel)}
    return {"t": t, "vehicle": z_up, "deck": deck, "h": h, "wz": wz, "u_z": u_z,
            "touchdown": touchdown}


def plot(motion: Motion, run: dict, path: Path, w_star: float) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    t = run["t"]
    ax[0].plot(t, run["vehicle"], label="vehicle")
    ax[0].plot(t, run["deck"], label="platform")
    ax[0].plot(t, run["h"], "--", label="height above platform h")
    ax[0].set_ylabel("m")
    ax[0].legend()
    ax[1].plot(t, run["wz"], label="w_z")
    ax[1].axhline(w_star, color="k", lw=0.8, ls=":", label="w*")
    ax[1].set_ylabel("1/s")
    ax[1].legend()
    ax[2].plot(t, run["u_z"])
    ax[2].set_ylabel("u_z (N)")
    ax[2].set_xlabel("t (s)")
    td = run["touchdown"]
    note = f"touchdown at {td['t_s']:.1f} s, {td['rel_speed_m_s']:.3f} m/s relative" if td else "no touchdown"
    fig.suptitle(f"{motion.title}\n{note}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(out_dir: Path, *, k: float, w_star: float, h0: float, seed: int) -> list[dict]:
    out_dir.mkdir(parents=True, exist_ok=True)
    results = []
    for motion in motions(seed):
        run = simulate(motion, k=k, w_star=w_star, h0=h0)
        path = out_dir / f"thesis_sim2_{motion.name}.png"
        plot(motion, run, path, w_star)
        results.append({"motion": motion.name, "png": str(path), "touchdown": run["touchdown"]})
    return results
