"""Cost of the whole per-frame flow pipeline against the bare Lucas-Kanade calls it makes.

Frames: a 640 x 480 rendered sequence (the test oracle's textured plane, combined motion with
rotation), 208 cells, one core (``cv2.setNumThreads(1)``).  Reference, measured in the
same run on the same preprocessed frames, points (the pipeline's per-cell corners) and
initial guesses: the two
``cv2.calcOpticalFlowPyrLK`` calls per frame (forward and backward) and nothing else.
Targets: ratio <= 1.3, >= 200 frames/s.  Prints one JSON line (the last line).

Run from the repository root: ``.venv/bin/python benchmarks/bench_flow_pipeline.py``.
"""
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _best(fn, repeats):
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main(n_frames: int = 60, repeats: int = 7) -> None:
    from flightmath import quaternion as quat
    from flightmath.camera import CameraParams
    from groundstation.flow import FlowParams, FlowPipeline
    from groundstation.flow.preprocess import Preprocessor
    from tests.groundstation.flow_scene import Motion, renderer_for

    cv2.setNumThreads(1)
    dt = 0.04
    motion = Motion(1.5, v_ned=(0.5, -0.3, 0.2), euler0_rad=(0.1, -0.1, 0.3),
                    omega_b=(0.15, -0.1, 0.3))
    rend = renderer_for(1.5)
    rng = np.random.default_rng(0)
    times = [k * dt for k in range(n_frames)]
    frames = [rend.render(motion, t, rng) for t in times]
    quats = [motion.attitude(t) for t in times]
    params = FlowParams()
    pipe = FlowPipeline(CameraParams(), params)

    def run_pipeline():
        pipe.reset()
        for img, t, q in zip(frames, times, quats):
            pipe.process(img, t, q)

    run_pipeline()
    valid = 0
    pipe.reset()
    for img, t, q in zip(frames, times, quats):
        est = pipe.process(img, t, q)
        valid += bool(est is not None and est.valid)

    # The reference: exactly the LK calls the pipeline makes, on the same inputs.
    # The points are the pipeline's own: its per-cell corners of the earlier frame (the
    # grid when the corners are off), and the guess is its rotation prediction.
    prep = [pipe.preprocess(f) for f in frames]
    prepared = [f.image for f in prep]
    trk = pipe.tracker
    calls = []
    n_points = []
    for k in range(1, n_frames):
        d_r = quat.to_matrix(quat.mul(quat.conj(quats[k - 1]), quats[k]))
        pts = pipe.features_of(prep[k - 1])
        rays = pipe.rays_of(pts)
        px, _ = pipe.sphere.pixels_of_body_rays(rays @ d_r)
        g = px.astype(np.float32).reshape(-1, 1, 2)
        p0 = pts.reshape(-1, 1, 2)
        n_points.append(len(pts))
        p1, _ = trk.lk(prepared[k - 1], prepared[k], p0, g)
        gb = (p1 + (p0 - g)).astype(np.float32)
        calls.append((prepared[k - 1], prepared[k], p0, g, p1, gb))
    kw = dict(winSize=trk.window, maxLevel=trk.levels, criteria=trk.criteria,
              flags=cv2.OPTFLOW_USE_INITIAL_FLOW, minEigThreshold=trk.min_eigenvalue)

    def run_bare():
        for a, b, p0, g, p1, gb in calls:
            cv2.calcOpticalFlowPyrLK(a, b, p0, g.copy(), **kw)
            cv2.calcOpticalFlowPyrLK(b, a, p1, gb.copy(), **kw)

    run_bare()
    # Interleave the two measurements so machine load affects both alike.
    t_pipe, t_bare = float("inf"), float("inf")
    for _ in range(repeats):
        t_pipe = min(t_pipe, _best(run_pipeline, 1))
        t_bare = min(t_bare, _best(run_bare, 1))
    n_pairs = n_frames - 1
    per_frame_pipe = t_pipe / n_frames          # every frame, the first one included
    per_pair_bare = t_bare / n_pairs

    # Preprocessing options, per frame.
    pre = {}
    for name in ("hist", "clahe", "none"):
        pp = Preprocessor(name, params.blur_ksize)
        pre[name] = _best(lambda: [pp(f) for f in frames], repeats) / n_frames

    print(json.dumps({
        "benchmark": "flow_pipeline",
        "image": "640x480", "cells": len(pipe.grid), "points_median": int(np.median(n_points)),
        "threads": 1,
        "lk_window_px": params.lk_window_px, "pyramid_levels": params.pyramid_levels,
        "frames": n_frames, "valid_estimates": valid,
        "pipeline_ms_per_frame": round(per_frame_pipe * 1e3, 3),
        "bare_lk_fwd_bwd_ms_per_frame": round(per_pair_bare * 1e3, 3),
        "ratio_pipeline_vs_bare_lk": round(per_frame_pipe / per_pair_bare, 3),
        "frames_per_s": round(1.0 / per_frame_pipe, 1),
        "preprocess_ms": {k: round(v * 1e3, 3) for k, v in pre.items()},
        "note": "OpenCV's Python binding cannot take prebuilt pyramids (opencv/opencv#4777): "
                "each LK call builds its own, in both the pipeline and the reference",
    }))


if __name__ == "__main__":
    main()
