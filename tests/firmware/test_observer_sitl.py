"""The new observer kinds (robust, vqf) flying the firmware in SITL.

The oracle is the simulator's truth: the demo ALT_HOLD flight (take-off, 10 s
hover with a pilot keeping it over the pad, LAND) must end landed and
disarmed, and the observer's tilt must track the true tilt in the hover.
"""
import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from firmware_sim import configs
from firmware_sim.sitl import Sitl, demo_script, summarise


def fly(kind, seed):
    fw = configs.load_firmware()
    fw = dataclasses.replace(fw, observer=dataclasses.replace(fw.observer, kind=kind))
    sitl = Sitl(configs.load_vehicle(), fw, configs.load_world(), configs.load_sensors(), seed=seed)
    assert sitl.firmware.observer.kind == kind
    return sitl.run(demo_script())


def tilt_error_deg(records):
    """Angle between the true and estimated body vertical (roll/pitch only)."""
    true = Rotation.from_euler("ZYX", np.array([r.euler_true_rad[::-1] for r in records]))
    est = Rotation.from_euler("ZYX", np.array([r.euler_est_rad[::-1] for r in records]))
    d_t, d_e = true.inv().apply([0.0, 0.0, 1.0]), est.inv().apply([0.0, 0.0, 1.0])
    return np.degrees(np.arccos(np.clip(np.sum(d_t * d_e, axis=1), -1.0, 1.0)))


@pytest.mark.parametrize("kind", ["robust", "vqf"])
def test_alt_hold_flight_lands_with_the_new_observers(kind):
    result = fly(kind, seed=0)
    s = summarise(result)
    print(kind, {k: s[k] for k in ("hover_height_mean_m", "hover_drift_m", "touchdown_speed_m_s")})
    assert s["disarmed_at_end"] and s["final_mode"] == "LAND"
    assert abs(s["hover_height_mean_m"] - 0.9) < 0.15
    hover = [r for r in result.records if r.label == "hover"]
    err = tilt_error_deg(hover)
    print(f"{kind}: hover tilt-estimate error RMS {np.sqrt(np.mean(err**2)):.3f} deg, max {err.max():.3f}")
    assert np.sqrt(np.mean(err**2)) < 1.0
