"""Cost of one 640x480 camera frame, against the bare OpenCV calls it is built on.

OpenCV runs on one thread (``cv2.setNumThreads(1)``).  Poses:
* ``floor``: 3 m over the floor, no deck in view;
* ``hover``: 1.5 m up, tilted and yawed, the deck filling about half the view
  (the costliest case: both planes warped, the deck edge blended);
* ``landing``: 0.5 m over the deck, which fills the view.

Reference, in the same run: one ``cv2.warpPerspective`` of the floor texture
onto the same canvas plus one ``cv2.remap`` with the same fixed-point maps;
the render cannot be cheaper than that.  ``capture`` adds noise, drift and
a shadow.  Best of N after warm-up; the issue's bar is <= 2 ms per frame.
Prints one JSON line.
"""
import json
import time

import cv2
import numpy as np


def _best_ms(fn, n=60, repeats=5) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - start) / n)
    return best * 1e3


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
    ours = {k: _best_ms(lambda p=p, q=q: cam.render(p, q, 0.0, plat)) for k, (p, q) in poses.items()}

    # The reference warps the floor texture level the floor pose uses, through its homography.
    w, h = cam.canvas_size
    p, q = poses["floor"]
    tex, m, border = cam._floor_warp(cam.r_camera_from_ned(q), p)
    canvas = cv2.warpPerspective(tex, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                 borderMode=border)

    def bare():
        c = cv2.warpPerspective(tex, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                borderMode=border)
        cv2.remap(c, cam._map1, cam._map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    t_bare = _best_ms(bare)
    t_warp = _best_ms(lambda: cv2.warpPerspective(
        tex, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=border))
    t_remap = _best_ms(lambda: cv2.remap(canvas, cam._map1, cam._map2, cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_REPLICATE))

    fx = EffectsParams(noise_sigma_grey=3.0, drift_gain_sigma=0.05, drift_offset_sigma_grey=5.0,
                       shadow_depth=0.4)
    real = Camera(params, SceneParams(effects=fx), np.random.default_rng(0))
    zeros = np.zeros(3)
    clock = [0.0]
    p, q = poses["hover"]

    def capture():
        clock[0] += 0.04
        real.expose(p, q, zeros, zeros, clock[0], plat)
    t_capture = _best_ms(capture)

    worst = max(ours.values())
    print(json.dumps({
        "benchmark": "camera_render_640x480",
        "render_floor_ms": round(ours["floor"], 3),
        "render_hover_ms": round(ours["hover"], 3),
        "render_landing_ms": round(ours["landing"], 3),
        "capture_with_effects_ms": round(t_capture, 3),
        "bare_warp_plus_remap_ms": round(t_bare, 3),
        "bare_warp_ms": round(t_warp, 3),
        "bare_remap_ms": round(t_remap, 3),
        "canvas_px": [w, h],
        "worst_vs_bare": round(worst / t_bare, 2),
        "floor_vs_bare": round(ours["floor"] / t_bare, 2),
    }))


if __name__ == "__main__":
    main()
