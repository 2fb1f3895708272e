"""The ground station's flow pipeline on the emulator's own camera renderer.

The two were written independently (the renderer as homographies plus a
distortion remap, the pipeline as LK on undistorted rays), so agreement with
the truth w = (v - v_t)/d here checks both against geometry.  Each scenario
renders 25 Hz frames along a known constant-velocity, constant-rate motion.
"""
import math

import numpy as np
import pytest

from firmware_sim.world.camera import Camera, SceneParams
from firmware_sim.world.platform import Platform, PlatformParams
from flightmath import quaternion as Q
from flightmath.camera import CameraParams
from groundstation.flow.pipeline import FlowParams, FlowPipeline

CAM = CameraParams()
DT = 1.0 / 25.0
FRAMES = 8

# name, start position NED (m), velocity NED (m/s), euler0 (deg), body rate (rad/s), deck
SCENARIOS = [
    ("x translation 0.5 m/s @1.5 m over floor", (30, 0, -1.5), (0.5, 0, 0), (0, 0, 0), (0, 0, 0), None),
    ("y translation 0.8 m/s @2 m over floor", (30, 0, -2.0), (0, 0.8, 0), (0, 0, 0), (0, 0, 0), None),
    ("descent 0.4 m/s @1 m over floor", (30, 0, -1.0), (0, 0, 0.4), (0, 0, 0), (0, 0, 0), None),
    ("high: 1 m/s @3 m over floor", (30, 0, -3.0), (0.6, -0.8, 0), (0, 0, 0), (0, 0, 0), None),
    ("low: 0.3 m/s @0.5 m over floor", (30, 0, -0.5), (0.3, 0, 0), (0, 0, 0), (0, 0, 0), None),
    ("rotation 1 rad/s roll @1.5 m", (30, 0, -1.5), (0, 0, 0), (0, 0, 0), (1.0, 0, 0), None),
    ("rotation 1 rad/s yaw @1.5 m", (30, 0, -1.5), (0, 0, 0), (0, 0, 0), (0, 0, 1.0), None),
    ("combined, tilt 15 deg @1.2 m", (30, 0, -1.2), (0.4, 0.2, 0.1), (15, -5, 30), (0.2, -0.3, 0.1), None),
    ("heaving deck under a hover @1 m", (0, 0, -1.5), (0, 0, 0), (0, 0, 0), (0, 0, 0), "sine"),
    ("over the deck, 0.4 m/s @0.8 m", (0, 0, -1.3), (0.4, 0, 0), (0, 0, 0), (0, 0, 0), "static"),
]


def deck(kind):
    if kind is None:   # a deck far away: only the floor is in view
        return Platform(PlatformParams(centre_ned_m=(-500.0, 0.0)))
    motion = dict(motion="sine", amplitude_m=0.15, frequency_hz=0.5) if kind == "sine" else {}
    return Platform(PlatformParams(base_height_m=0.5, half_size_m=6.0, **motion))


def run_scenario(camera, start, vel, euler0, rate, kind, estimator):
    plat = deck(kind)
    pipe = FlowPipeline(CAM, FlowParams(estimator=estimator))
    p0, v = np.array(start, float), np.array(vel, float)
    q = Q.from_euler(*np.radians(euler0))
    errs, truths, invalid = [], [], 0
    for k in range(FRAMES + 1):
        t = k * DT
        p = p0 + v * t
        qk = Q.integrate(q, np.array(rate, float), t) if any(rate) else q
        est = pipe.process(camera.render(p, qk, t, plat), t, qk)
        if est is None:
            continue
        if not est.valid:
            invalid += 1
            continue
        tm = est.t_s
        pm = p0 + v * tm
        over = plat.params.centre_ned_m[0] != -500.0
        height = -pm[2] - (float(plat.height_m(tm)) if over else 0.0)
        v_t = plat.velocity_ned_m_s(tm) if over else np.zeros(3)
        truth = (v - v_t) / height
        errs.append(est.w_ned - truth)
        truths.append(truth)
    return np.array(errs), np.array(truths), invalid


@pytest.fixture(scope="module")
def camera():
    return Camera(CAM, SceneParams(), np.random.default_rng(0))


@pytest.mark.parametrize("scenario", SCENARIOS, ids=[s[0] for s in SCENARIOS])
def test_lsq_flow_matches_truth_on_rendered_frames(camera, scenario):
    name, *args = scenario
    errs, truths, invalid = run_scenario(camera, *args, "lsq")
    assert invalid == 0 and len(errs) == FRAMES
    rms = np.sqrt((errs ** 2).mean(axis=0))
    mag = np.linalg.norm(truths, axis=1).mean()
    assert rms[0] <= 0.05 * mag + 0.01 and rms[1] <= 0.05 * mag + 0.01, (name, rms, mag)
    assert rms[2] <= 0.10 * mag + 0.02, (name, rms, mag)
    if "rotation" in name:
        assert np.abs(errs).max() < 0.02          # |w| < 0.02 for pure rotation at 1 rad/s


def test_print_table_of_both_estimators(camera):
    """Prints both estimators' errors per scenario, and holds the cap integral (the lsq one
    is held above) to the truth: at least one valid estimate per scenario (at 15 deg tilt
    the cap mostly leaves the field of view), lateral error within the lsq bound, vertical
    within twice its relative bound (measured: at most 0.067 1/s, combined motion)."""
    rows, failures = [], []
    for name, *args in SCENARIOS:
        line = [f"{name:<42}"]
        for est in ("lsq", "cap"):
            errs, truths, invalid = run_scenario(camera, *args, est)
            if len(errs) == 0:
                line.append(f"{'invalid (' + str(invalid) + ')':>26}")
                if est == "cap":
                    failures.append((name, "no valid estimate"))
                continue
            rms = np.sqrt((errs ** 2).mean(axis=0))
            line.append(" ".join(f"{e:8.4f}" for e in rms) + (f" ({invalid} inv)" if invalid else ""))
            mag = np.linalg.norm(truths, axis=1).mean()
            if est == "cap" and not (max(rms[0], rms[1]) <= 0.05 * mag + 0.01
                                     and rms[2] <= 0.20 * mag + 0.02):
                failures.append((name, rms, mag))
        rows.append("  ".join(line))
    print("\nscenario                                   lsq rms err x y z (1/s)     cap rms err x y z (1/s)")
    print("\n".join(rows))
    assert not failures, failures


def test_textureless_black_and_foreign_frames_are_invalid(camera):
    pipe = FlowPipeline(CAM, FlowParams())
    q = Q.identity()
    plat = deck(None)
    img = camera.render(np.array([30, 0, -1.5]), q, 0.0, plat)
    assert pipe.process(img, 0.0, q) is None
    black = np.zeros_like(img)
    est = pipe.process(black, DT, q)
    assert not est.valid and est.w_ned is None and est.reason
    pipe.reset()
    pipe.process(img, 0.0, q)
    flat = np.full_like(img, 128)
    est = pipe.process(flat, DT, q)
    assert not est.valid and est.w_ned is None
    pipe.reset()
    pipe.process(img, 0.0, q)
    other = camera.render(np.array([60, 7, -1.5]), Q.from_euler(0, 0, math.radians(40)), DT, plat)
    est = pipe.process(other, DT, q)
    assert not est.valid and est.w_ned is None
