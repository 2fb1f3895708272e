"""Cost of one attitude-observer update, against two references run here.

References, measured in the same run on the same samples:
* vqf's ``VQF.update`` (Laidig & Seel's C++ filter behind a Cython call, one
  sample per call as a firmware loop would use it; issue 15's reference),
* imufusion's ``Ahrs.update`` (x-io's Fusion, a C filter behind a Python call),
* ahrs's ``Mahony.updateMARG`` (pure numpy, the Python filter people reach for).

Ours (conditioned, standard, robust, and vqf wrapped as an observer kind) are
called through the firmware's own interface
(``Observer.step(state, gyro, accel, mag, dt) -> state``), i.e. including the
Python call and the state object, as the firmware pays it.  Issue 15's bar for
the robust variant is <= 5 us per update.  Prints one JSON line (the last);
ratios < 1 mean ours is cheaper.
"""
import json
import time

import numpy as np


def _best_per_call(fn, n, repeats=5) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn(n)
        best = min(best, (time.perf_counter() - start) / n)
    return best


def main(n: int = 20000) -> None:
    import imufusion
    import vqf
    from ahrs.filters import Mahony

    from firmware_sim.firmware.observer import Observer, ObserverParams, ObserverState
    from flightmath.magnetometer_model import THUNDER_BAY_FIELD_NED_GAUSS as FIELD
    from flightmath.vehicle import GRAVITY_M_S2 as G

    rng = np.random.default_rng(0)
    gyro = rng.normal(0, 0.1, (n, 3))
    accel = np.array([0, 0, -G]) + rng.normal(0, 0.3, (n, 3))
    mag = np.array(FIELD) + rng.normal(0, 0.003, (n, 3))
    dt = 0.01
    results = {}
    for kind in ("conditioned", "standard", "robust", "vqf"):
        obs = Observer(ObserverParams(kind=kind), FIELD)

        def ours(m, obs=obs):
            s = ObserverState()
            for k in range(m):
                s = obs.step(s, gyro[k], accel[k], mag[k], dt)
        ours(100)  # compile
        results[kind] = _best_per_call(ours, n)

    ref_vqf = vqf.VQF(dt)
    g_c, a_c, m_c = (np.ascontiguousarray(x) for x in (gyro, accel, mag))
    rows = [(g_c[k], a_c[k], m_c[k]) for k in range(n)]

    def ref_vqf_update(m):
        upd = ref_vqf.update
        for k in range(m):
            g, a, mm = rows[k]
            upd(g, a, mm)
    t_vqf = _best_per_call(ref_vqf_update, n)

    fusion = imufusion.Ahrs()
    g_deg, a_g, m_ut = np.degrees(gyro), accel / -G, mag * 100.0

    def ref_fusion(m):
        for k in range(m):
            fusion.update(g_deg[k], a_g[k], m_ut[k])
    t_fusion = _best_per_call(ref_fusion, n)

    mahony = Mahony(frequency=100.0)

    def ref_mahony(m):
        q = np.array([1.0, 0, 0, 0])
        for k in range(m):
            q = mahony.updateMARG(q, gyro[k], -accel[k], mag[k])
    t_mahony = _best_per_call(ref_mahony, min(n, 5000))

    print(json.dumps({
        "benchmark": "observer_update",
        "conditioned_us": round(results["conditioned"] * 1e6, 2),
        "standard_us": round(results["standard"] * 1e6, 2),
        "robust_us": round(results["robust"] * 1e6, 2),
        "vqf_observer_us": round(results["vqf"] * 1e6, 2),
        "vqf_update_us": round(t_vqf * 1e6, 2),
        "robust_vs_vqf_update": round(results["robust"] / t_vqf, 2),
        "imufusion_c_us": round(t_fusion * 1e6, 2),
        "ahrs_mahony_us": round(t_mahony * 1e6, 2),
        "conditioned_vs_imufusion": round(results["conditioned"] / t_fusion, 2),
        "conditioned_vs_ahrs_mahony": round(results["conditioned"] / t_mahony, 3),
        "standard_vs_ahrs_mahony": round(results["standard"] / t_mahony, 3),
    }))


if __name__ == "__main__":
    main()
