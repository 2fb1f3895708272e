"""Cost of one 640x480 camera frame, against the bare OpenCV calls it is built on.

OpenCV runs on one thread (``cv2.setNumThreads(1)``); numba kernels are single-threaded.
Poses:
* ``floor``: 3 m over the floor, no deck in view;
* ``hover``: 1.5 m up, tilted and yawed, the 1.2 m deck filling about half the view
  (the costliest render: both planes, the deck edge blended);
* ``landing``: 0.8 m over the deck, which fills the view;
* ``capture``: ``expose`` at the hover pose with the realism switches on (sensor noise,
  brightness/contrast drift, the moving shadow): the worst case per frame;
* ``capture_blur`` (for information): the same with 4-sample motion blur (4 renders).

References, in the same run: ``bare_remap``: one ``cv2.remap`` of a 640x480 frame through
fixed-point (CV_16SC2) lens maps from a canvas, the least any distorted frame can cost with
OpenCV; ``bare_warp_plus_remap``: the previous renderer's floor-only minimum (a
``cv2.warpPerspective`` of the floor texture onto the canvas, then that remap);
``atlas_remap``: the renderer's own ``cv2.remap`` step at the hover pose.

Timing: each case is run in ``repeats`` batches of ``n`` frames, interleaved with the
other cases (so a burst of load elsewhere hits them all alike); ``*_ms`` is the best
batch's mean per frame, ``*_median_ms`` the median batch's.  The issue's bar: <= 2 ms per
frame.  Prints one JSON line.
"""
import json
import time

import cv2
import numpy as np


def _timings(cases: dict, n=30, repeats=15) -> dict:
    for fn in cases.values():                    # warm-up (and JIT compilation)
        fn()
    batches = {k: [] for k in cases}
    for _ in range(repeats):
        for k, fn in cases.items():
            start = time.perf_counter()
            for _ in range(n):
                fn()
            batches[k].append((time.perf_counter() - start) / n * 1e3)
    return {k: (min(v), float(np.median(v))) for k, v in batches.items()}


def main() -> None:
    cv2.setNumThreads(1)
    from flightmath.camera import CameraParams
    from flightmath.quaternion import from_euler
    from firmware_sim.world.camera import Camera, EffectsParams, SceneParams
    from firmware_sim.world.platform import Platform, PlatformParams

    params = CameraParams()
    cam = Camera(params, SceneParams(), np.random.default_rng(0))
    plat = Platform(PlatformParams())
    poses = {
        "floor": (np.array([4.0, 4.0, -3.0]), from_euler(0.02, -0.03, 0.2)),
        "hover": (np.array([0.5, 0.3, -1.5]), from_euler(0.05, -0.1, 0.3)),
        "landing": (np.array([0.0, 0.0, -0.8]), from_euler(0.02, 0.03, 0.0)),
    }
    cases = {k: (lambda p=p, q=q: cam.render(p, q, 0.0, plat)) for k, (p, q) in poses.items()}

    fx = EffectsParams(noise_sigma_grey=3.0, drift_gain_sigma=0.05, drift_offset_sigma_grey=5.0,
                       shadow_depth=0.4)
    real = Camera(params, SceneParams(effects=fx), np.random.default_rng(0))
    blur = Camera(params, SceneParams(effects=EffectsParams(**{
        **{f: getattr(fx, f) for f in ("noise_sigma_grey", "drift_gain_sigma",
                                       "drift_offset_sigma_grey", "shadow_depth")},
        "exposure_s": 0.01, "blur_samples": 4})), np.random.default_rng(0))
    zeros = np.zeros(3)
    velocity = np.array([0.5, 0.2, 0.0])
    clock = [0.0]
    p_h, q_h = poses["hover"]

    def capture():
        clock[0] += 0.04
        real.expose(p_h, q_h, zeros, zeros, clock[0], plat)

    def capture_blur():
        clock[0] += 0.04
        blur.expose(p_h, q_h, velocity, zeros, clock[0], plat)
    cases["capture"] = capture
    cases["capture_blur"] = capture_blur

    # References.  The lens maps as OpenCV fixed point, from the renderer's tables.
    w, h = params.width_px, params.height_px
    map_x = (np.arange(w, dtype=np.float32) + cam.rays.dx.reshape(h, w) * cam.rays.inv).astype(np.float32)
    map_y = (np.arange(h, dtype=np.float32)[:, None] + cam.rays.dy.reshape(h, w) * cam.rays.inv).astype(np.float32)
    map1, map2 = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)
    cw, ch = cam.canvas_size
    p_f, q_f = poses["floor"]
    k, m, _, _ = cam.planes.floor_level(cam.r_camera_from_ned(q_f), p_f)
    tex = cam.textures.floor.levels[k]
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    canvas = cv2.warpPerspective(tex, m, (cw, ch), flags=flags, borderMode=cv2.BORDER_REPLICATE)
    cam.render(p_h, q_h, 0.0, plat)                              # leaves the hover maps
    atlas = cam.textures.atlas.image
    amx, amy = cam._mx.reshape(h, w).copy(), cam._my.reshape(h, w).copy()

    def bare_warp_plus_remap():
        c = cv2.warpPerspective(tex, m, (cw, ch), flags=flags, borderMode=cv2.BORDER_REPLICATE)
        cv2.remap(c, map1, map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    cases["bare_remap"] = lambda: cv2.remap(canvas, map1, map2, cv2.INTER_LINEAR,
                                            borderMode=cv2.BORDER_REPLICATE)
    cases["bare_warp_plus_remap"] = bare_warp_plus_remap
    cases["atlas_remap"] = lambda: cv2.remap(atlas, amx, amy, cv2.INTER_LINEAR,
                                             borderMode=cv2.BORDER_REPLICATE)

    t = _timings(cases)
    out = {"benchmark": "camera_render_640x480"}
    for name in ("floor", "hover", "landing"):
        out[f"render_{name}_ms"] = round(t[name][0], 3)
        out[f"render_{name}_median_ms"] = round(t[name][1], 3)
    out["capture_with_effects_ms"] = round(t["capture"][0], 3)
    out["capture_with_effects_median_ms"] = round(t["capture"][1], 3)
    out["capture_blur4_ms"] = round(t["capture_blur"][0], 3)
    for name in ("bare_remap", "bare_warp_plus_remap", "atlas_remap"):
        out[f"{name}_ms"] = round(t[name][0], 3)
    worst = max(t[k][0] for k in ("floor", "hover", "landing", "capture"))
    worst_median = max(t[k][1] for k in ("floor", "hover", "landing", "capture"))
    out.update({
        "canvas_px": [cw, ch],
        "worst_ms": round(worst, 3),
        "worst_median_ms": round(worst_median, 3),
        "worst_vs_bare_remap": round(worst / t["bare_remap"][0], 2),
        "worst_vs_bare": round(worst / t["bare_warp_plus_remap"][0], 2),
        "floor_vs_bare": round(t["floor"][0] / t["bare_warp_plus_remap"][0], 2),
        "meets_2ms": bool(worst <= 2.0),
    })
    print(json.dumps(out))


if __name__ == "__main__":
    main()
