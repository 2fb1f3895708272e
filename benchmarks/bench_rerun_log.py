"""Cost of one flight-loop tick of Rerun telemetry, and the .rrd bytes it adds.

One tick = everything the flight loop logs at 25 Hz: ``frame`` (640x480 grey image, 208
tracked points and flow arrows), ``flow``, ``setpoint``, ``attitude`` (with position),
``heights``, ``positions``, ``motors``, ``link`` and ``phase``, to a ``save:`` sink.
Images: emulator camera renders (a textured floor from a drifting pose), so JPEG sizes
are those of the scene the flow sees, not of noise.  Prints one JSON line.
"""
import json
import os
import sys
import tempfile
import time
from types import SimpleNamespace

import cv2
import numpy as np


def _synthetic_frames(n: int):
    """Floor-like texture (blurred noise at a few scales) sliding a pixel a frame."""
    rng = np.random.default_rng(0)
    big = np.zeros((520, 700))
    for cell, weight in ((4, 1.0), (16, 1.5), (64, 2.0)):
        small = rng.random((520 // cell + 2, 700 // cell + 2))
        big += weight * cv2.resize(small, None, fx=cell, fy=cell,
                                   interpolation=cv2.INTER_CUBIC)[:520, :700]
    big = cv2.GaussianBlur(big, (3, 3), 0)
    big = (255 * (big - big.min()) / np.ptp(big)).astype(np.uint8)
    noise = rng.normal(0, 3, (n, 480, 640))
    return [np.clip(big[i:i + 480, i:i + 640] + noise[i], 0, 255).astype(np.uint8)
            for i in range(n)]


def _frames(n: int):
    """Emulator renders when the emulator camera imports, else the synthetic floor."""
    try:
        return _emulator_frames(n), "emulator"
    except Exception:     # the benchmark should still run while the camera is being worked on
        return _synthetic_frames(n), "synthetic"


def _emulator_frames(n: int):
    from flightmath.camera import CameraParams
    from flightmath.quaternion import from_euler
    from firmware_sim.world.camera import Camera, SceneParams
    from firmware_sim.world.platform import Platform, PlatformParams

    cam = Camera(CameraParams(), SceneParams(), np.random.default_rng(0))
    plat = Platform(PlatformParams())
    out = []
    for i in range(n):
        p = np.array([0.5 + 0.01 * i, 0.3, -1.5])
        img = cam.render(p, from_euler(0.05, -0.1, 0.3 + 0.002 * i), 0.04 * i, plat)
        out.append(img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    return out


def _tick(tel, i, img, pts, nxt, report):
    t = 0.04 * i
    q = np.array([0.99, 0.05, -0.08, 0.1])
    q /= np.linalg.norm(q)
    tel.frame(t, img, pts, nxt)
    tel.flow(t, [0.1, -0.05, 0.2], True, 180, 0.12)
    tel.setpoint(t, [0.5, -0.3, 14.0], q, 14.1)
    tel.attitude(t, q, [0.5, 0.3, -1.5])
    tel.heights(t, 1.5, 1.48, 1.5)
    tel.positions(t, [0.5, 0.3, -1.5], [0.52, 0.29, -1.5])
    tel.motors(t, [1500, 1510, 1490, 1505])
    tel.link(t, report)
    tel.phase(t, "HOVER")


def run(n_frames: int, **kwargs):
    from groundstation.telemetry import RerunTelemetry

    rng = np.random.default_rng(1)
    frames, source = _frames(16)
    pts = (rng.random((208, 2)) * [640, 480]).astype(np.float32)
    nxt = pts + rng.normal(0, 1, pts.shape).astype(np.float32)
    report = SimpleNamespace(loss_fraction=0.01, rx_bytes_per_s=3000.0, tx_bytes_per_s=400.0,
                             rtt_last_s=0.012, bad_data=0)
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "bench.rrd")
        tel = RerunTelemetry(f"save:{path}", **kwargs)
        for i in range(10):                       # warm-up
            _tick(tel, i, frames[i % 16], pts, nxt, report)
        tel.rec.flush()
        size0 = os.path.getsize(path)
        times = []
        for i in range(10, 10 + n_frames):
            start = time.perf_counter()
            _tick(tel, i, frames[i % 16], pts, nxt, report)
            times.append(time.perf_counter() - start)
        tel.close()
        size = os.path.getsize(path) - size0
    times = np.array(times) * 1e3
    return {"median_ms": round(float(np.median(times)), 3),
            "p95_ms": round(float(np.percentile(times, 95)), 3),
            "bytes_per_frame": int(size / n_frames), "images": source}


def main() -> None:
    cv2.setNumThreads(1)
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 200
    out = {
        "default_jpeg50": run(n),
        "jpeg75": run(n, jpeg_quality=75),
        "jpeg50_image_every_5": run(n, image_every=5),
        "raw_gray": run(n, jpeg_quality=None),
        "no_image": run(n, image_every=10 ** 9),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
