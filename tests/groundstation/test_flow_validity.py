"""Frames that cannot give a trustworthy flow give ``valid=False`` with a reason, never a number."""
from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from flightmath.camera import CameraParams
from flightmath.params import ConfigError, from_dict
from groundstation.flow import FlowParams, FlowPipeline, flow_between

from .flow_scene import Motion, PlaneRenderer, renderer_for

DT = 0.04
Q = np.array([1.0, 0, 0, 0])
MOTION = Motion(1.5, v_ned=(0.4, 0.1, 0.0))


@pytest.fixture(scope="module")
def frames():
    rend = renderer_for(1.5)
    rng = np.random.default_rng(11)
    return [rend.render(MOTION, k * DT, rng) for k in range(3)]


def assert_invalid(est, *words):
    assert est is not None and not est.valid
    assert est.w_ned is None
    assert any(w in est.reason for w in words), est.reason


def test_first_frame_gives_none_then_a_valid_estimate(frames):
    pipe = FlowPipeline()
    assert pipe.process(frames[0], 0.0, Q) is None
    est = pipe.process(frames[1], DT, Q)
    assert est.valid and est.reason == ""
    assert est.t_s == pytest.approx(DT / 2)
    assert np.allclose(est.w_ned, MOTION.true_w(DT / 2), atol=0.01)
    assert est.n_tracked >= 150 and est.n_inliers >= 150 and est.residual_rms_px < 0.2
    with pytest.raises(ValueError):
        est.w_ned[0] = 1.0          # the estimate is immutable


def test_textureless_floor(frames):
    rng = np.random.default_rng(1)
    flat = [np.clip(128 + rng.normal(0, 2, (480, 640)), 0, 255).astype(np.uint8) for _ in range(2)]
    assert_invalid(flow_between(*flat, 0.0, DT, Q, Q), "textureless")


def test_smoothly_shaded_floor_is_textureless_too():
    v, u = np.mgrid[0:480, 0:640]
    shade = (60 + 120 * np.exp(-((u - 320) ** 2 + (v - 240) ** 2) / 2e5)).astype(np.uint8)
    assert_invalid(flow_between(shade, shade, 0.0, DT, Q, Q), "textureless")


def test_black_frame(frames):
    black = np.zeros((480, 640), np.uint8)
    assert_invalid(flow_between(frames[0], black, 0.0, DT, Q, Q), "dark")
    assert_invalid(flow_between(black, frames[0], 0.0, DT, Q, Q), "dark")
    white = np.full((480, 640), 255, np.uint8)
    assert_invalid(flow_between(frames[0], white, 0.0, DT, Q, Q), "saturated")


@pytest.mark.parametrize("estimator", ["lsq", "cap"])
def test_frame_from_the_wrong_sequence(frames, estimator):
    other = PlaneRenderer(texels_per_m=CameraParams().fx_px / 1.5, seed=99).render(
        MOTION, DT, np.random.default_rng(2))
    est = flow_between(frames[0], other, 0.0, DT, Q, Q,
                       params=FlowParams(estimator=estimator))
    assert_invalid(est, "tracked", "inliers", "residual", "fit")


def test_bad_times_and_attitudes(frames):
    assert_invalid(flow_between(frames[0], frames[1], DT, DT, Q, Q), "interval")
    assert_invalid(flow_between(frames[0], frames[1], DT, 0.0, Q, Q), "interval")
    assert_invalid(flow_between(frames[0], frames[1], 0.0, 1.0, Q, Q), "interval")
    assert_invalid(flow_between(frames[0], frames[1], 0.0, DT, None, Q), "attitude")
    assert_invalid(flow_between(frames[0], frames[1], 0.0, DT, Q, [np.nan, 0, 0, 0]), "attitude")
    assert_invalid(flow_between(frames[0], frames[1], 0.0, DT, Q, [2.0, 0, 0, 0]), "attitude")


def test_pipeline_recovers_after_a_bad_frame(frames):
    pipe = FlowPipeline()
    pipe.process(frames[0], 0.0, Q)
    assert_invalid(pipe.process(np.zeros((480, 640), np.uint8), DT, Q), "dark")
    assert_invalid(pipe.process(frames[1], 2 * DT, Q), "dark")   # pair (black, frame 1)
    est = pipe.process(frames[2], 3 * DT, Q)                      # pair (frame 1, frame 2)
    assert est.valid


def test_colour_frames_are_accepted_and_bad_shapes_refused(frames):
    bgr = [np.repeat(f[:, :, None], 3, axis=2) for f in frames[:2]]
    assert flow_between(*bgr, 0.0, DT, Q, Q).valid
    with pytest.raises(ValueError):
        flow_between(frames[0].astype(np.float32), frames[1], 0.0, DT, Q, Q)


def test_params_schema_is_strict():
    p = from_dict({"n_points": 208, "estimator": "cap", "fb_threshold_px": 0.7}, FlowParams)
    assert p.estimator == "cap" and p.fb_threshold_px == 0.7
    with pytest.raises(ConfigError, match="estimator"):
        from_dict({"estimator": "mean"}, FlowParams)
    with pytest.raises(ConfigError, match="unknown key"):
        from_dict({"n_point": 208}, FlowParams)
    with pytest.raises(ValueError):
        FlowPipeline(params=replace(FlowParams(), plane_normal_ned=(0.0, 0.0, 0.5)))


def test_ground_station_flow_does_not_import_the_emulator():
    code = ("import sys, groundstation.flow; "
            "bad = [m for m in sys.modules if m.startswith('firmware_sim')]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)
