"""The whole pipeline on rendered image sequences against the truth ``(v - v_t)/d``.

Frames come from :mod:`.flow_scene` (geometry only; no pipeline code).  The issue's bar,
per axis, RMS over the sequence: ``<= 5% |w| + 0.01 1/s`` on x and y, ``<= 10% |w| + 0.02 1/s``
on z, for the least-squares estimator and, wherever it answers, the cap.  Both estimators
run on the same frames; the table of both against the bar is printed (``pytest -s``, or run
``python -m tests.groundstation.test_flow_images``).
"""
from __future__ import annotations

import numpy as np
import pytest

from flightmath.camera import CameraParams
from groundstation.flow import FlowParams, FlowPipeline

from .flow_scene import Motion, renderer_for

DT = 0.04          # 25 Hz (thesis 5.2)
N_FRAMES = 6
DEG = np.pi / 180

SCENARIOS = {
    "x translation 0.5 m/s @1.5 m": Motion(1.5, v_ned=(0.5, 0, 0)),
    "y translation 0.8 m/s @2 m": Motion(2.0, v_ned=(0, 0.8, 0)),
    "descent 0.5 m/s @1 m": Motion(1.0, v_ned=(0, 0, 0.5)),
    "climb 0.3 m/s @2 m": Motion(2.0, v_ned=(0, 0, -0.3)),
    "rotation 1 rad/s roll @1.5 m": Motion(1.5, omega_b=(1.0, 0, 0)),
    "rotation 1 rad/s pitch @1.5 m": Motion(1.5, omega_b=(0, 1.0, 0)),
    "rotation 1 rad/s yaw @1.5 m": Motion(1.5, omega_b=(0, 0, 1.0)),
    "combined, tilt 15 deg @1.2 m": Motion(1.2, v_ned=(0.4, -0.3, 0.2),
                                           euler0_rad=(8 * DEG, -15 * DEG, 30 * DEG),
                                           omega_b=(0.3, -0.5, 0.2)),
    "combined, roll 15 deg @2 m": Motion(2.0, v_ned=(-0.3, 0.5, 0.1),
                                         euler0_rad=(15 * DEG, 3 * DEG, 0),
                                         omega_b=(0.2, 0.2, -0.4)),
    "low: 0.3 m/s @0.5 m": Motion(0.5, v_ned=(0.3, 0.1, 0)),
    "high: 1 m/s @3 m": Motion(3.0, v_ned=(0.7, -0.7, 0)),
    "fast: 1.5 m/s @1 m (43 px/frame)": Motion(1.0, v_ned=(1.5, 0, 0)),
    "heaving platform, hover @2 m": Motion(2.0, heave_amp_m=0.15, heave_hz=0.5),
    "platform moving east, hover @1.5 m": Motion(1.5, v_plane_ned=(0, 0.6, 0)),
}
# Harder imaging on a combined motion: sensor noise 4 grey levels, +-15 % lighting flicker.
HARD = {"combined, noise 4 + flicker @1.5 m": (Motion(1.5, v_ned=(0.3, 0.2, 0.15),
                                                      euler0_rad=(5 * DEG, 5 * DEG, 0),
                                                      omega_b=(0.4, -0.3, 0.1)),
                                               dict(noise_grey=4.0, flicker=0.15))}


def bar(w_norm):
    return np.array([0.05 * w_norm + 0.01, 0.05 * w_norm + 0.01, 0.10 * w_norm + 0.02])


def run_scenario(motion: Motion, estimators=("lsq", "cap"), seed=0, n_frames=N_FRAMES,
                 params: FlowParams = FlowParams(), noise_grey=1.0, flicker=0.0):
    """Feed the same frames to one pipeline per estimator.

    Returns ``{estimator: (errors (K, 3) or None rows for invalid, truths (K, 3), reasons)}``."""
    from dataclasses import replace
    rend = renderer_for(motion.height_m, noise_grey=noise_grey)
    rng = np.random.default_rng(seed)
    pipes = {e: FlowPipeline(CameraParams(), replace(params, estimator=e)) for e in estimators}
    out = {e: ([], [], []) for e in estimators}
    t0 = 0.3   # heave phase away from zero velocity
    for k in range(n_frames):
        t = t0 + k * DT
        img = rend.render(motion, t, rng)
        if flicker:
            gain = 1.0 + flicker * (1 if k % 2 else -1)
            img = np.clip(img * gain, 0, 255).astype(np.uint8)
        q = motion.attitude(t)
        for e, pipe in pipes.items():
            est = pipe.process(img, t, q)
            if est is None:
                continue
            truth = motion.true_w(est.t_s)
            errs, truths, reasons = out[e]
            truths.append(truth)
            errs.append(est.w_ned - truth if est.valid else None)
            reasons.append(est.reason)
    return out


def summarise(result):
    errs, truths, reasons = result
    truths = np.array(truths)
    w_norm = float(np.sqrt(np.mean(np.sum(truths ** 2, axis=1))))
    good = [e for e in errs if e is not None]
    if len(good) < len(errs):
        return w_norm, None, next(r for r in reasons if r)
    rms = np.sqrt(np.mean(np.array(good) ** 2, axis=0))
    return w_norm, rms, ""


def table(results) -> str:
    lines = [f"{'scenario':38s} {'|w| 1/s':>8s}  {'lsq rms err x, y, z (1/s)':>27s}   "
             f"{'cap rms err x, y, z (1/s)':>27s}   bar x/y, z"]
    for name, res in results.items():
        cells = []
        w_norm = None
        for e in ("lsq", "cap"):
            if e not in res:
                cells.append(f"{'-':>27s}")
                continue
            w_norm, rms, why = summarise(res[e])
            if rms is None:
                cells.append(f"{'invalid: ' + why[:18]:>27s}")
            else:
                cells.append("{:8.4f} {:8.4f} {:8.4f}".format(*rms) + "  ")
        b = bar(w_norm)
        lines.append(f"{name:38s} {w_norm:8.3f}  {cells[0]:>27s}   {cells[1]:>27s}   "
                     f"{b[0]:.3f}, {b[2]:.3f}")
    return "\n".join(lines)


def all_results():
    res = {name: run_scenario(m, seed=i) for i, (name, m) in enumerate(SCENARIOS.items())}
    for i, (name, (m, kw)) in enumerate(HARD.items()):
        res[name] = run_scenario(m, seed=100 + i, **kw)
    return res


@pytest.fixture(scope="module")
def results():
    return all_results()


@pytest.mark.parametrize("name", list(SCENARIOS) + list(HARD))
def test_lsq_meets_the_accuracy_bar(results, name):
    w_norm, rms, why = summarise(results[name]["lsq"])
    assert rms is not None, why
    assert np.all(rms <= bar(w_norm)), (rms, bar(w_norm))


@pytest.mark.parametrize("name", list(SCENARIOS) + list(HARD))
def test_the_cap_meets_the_bar_wherever_it_answers(results, name):
    """The table's cap column against the truth: every estimate it calls valid is within
    the same bar (RMS over those frames), and every one it refuses carries its reason."""
    errs, truths, reasons = results[name]["cap"]
    assert errs, "no estimate at all"
    w_norm = float(np.sqrt(np.mean(np.sum(np.array(truths) ** 2, axis=1))))
    good = [e for e in errs if e is not None]
    if good:
        rms = np.sqrt(np.mean(np.square(good), axis=0))
        assert np.all(rms <= bar(w_norm)), (rms, bar(w_norm))
    assert all(why for e, why in zip(errs, reasons) if e is None)


@pytest.mark.parametrize("name", [n for n in SCENARIOS if n.startswith("rotation")])
def test_pure_rotation_leaves_no_flow(results, name):
    errs, truths, _ = results[name]["lsq"]
    assert np.allclose(truths, 0.0)
    assert max(np.linalg.norm(e) for e in errs) < 0.02


def test_lsq_beats_the_cap_where_both_answer(results):
    """The default is the better estimator: over the scenarios where the cap fits in the field
    of view, the least-squares error is smaller on every axis in aggregate."""
    lsq, cap = [], []
    for res in results.values():
        _, r_cap, _ = summarise(res["cap"])
        _, r_lsq, _ = summarise(res["lsq"])
        if r_cap is not None:
            cap.append(r_cap)
            lsq.append(r_lsq)
    print("\n" + table(results))          # the numbers compared here (pytest -s)
    assert len(cap) >= 5
    rms = lambda rows: np.sqrt(np.mean(np.square(rows), axis=0))  # noqa: E731
    assert np.all(rms(lsq) < rms(cap))


def test_cap_refuses_when_the_tilt_pushes_it_out_of_view(results):
    _, rms, why = summarise(results["combined, tilt 15 deg @1.2 m"]["cap"])
    assert rms is None and "field of view" in why


def test_rotation_prediction_keeps_tracking_at_3_5_rad_s():
    """140 px of image motion per frame: seeded with the attitude increment LK still locks on;
    without the seed it loses the points, and says so rather than returning a number."""
    from dataclasses import replace
    m = Motion(1.5, v_ned=(0.3, 0, 0), euler0_rad=(0, -1.05, 0), omega_b=(0, 3.5, 0))
    on = run_scenario(m, estimators=("lsq",), n_frames=4)["lsq"]
    w_norm, rms, why = summarise(on)
    assert rms is not None and np.all(rms <= bar(w_norm)), why
    off = run_scenario(m, estimators=("lsq",), n_frames=4,
                       params=replace(FlowParams(), predict_rotation=False))["lsq"]
    assert all(e is None for e in off[0]) and all("tracked" in r for r in off[2])


if __name__ == "__main__":
    print(table(all_results()))
