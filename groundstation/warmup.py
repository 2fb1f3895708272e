"""The ground station's kernels, compiled before it connects (see :mod:`flightmath.warmup`).

The flight loop calls the shared quaternion kernels on every frame (flow
derotation, the thrust-vector -> attitude setpoint, the attitude buffer's
slerp).  On a cold cache their first calls cost seconds: in real time that is
a stall on the first frames.  A throw-away pipeline runs here on two frames
of a seeded random texture, with the same argument types as in flight;
nothing of the real pipeline's state is touched.
"""
from __future__ import annotations

import time

import numpy as np

from flightmath.quaternion import from_euler, mul, to_euler
from flightmath.warmup import compile_shared_kernels

from .control.thrust_vector import attitude_from_thrust_vector
from .flow.pipeline import FlowPipeline
from .link.telemetry import slerp


def warm_up(camera) -> float:
    """Run the frame path once; return the seconds it took."""
    start = time.perf_counter()
    compile_shared_kernels()
    rng = np.random.default_rng(0)
    texture = (rng.random((camera.height_px // 8 + 2, camera.width_px // 8 + 2)) * 255).astype(np.uint8)
    big = np.kron(texture, np.ones((8, 8), np.uint8))
    pipeline = FlowPipeline(camera)
    q = from_euler(0.0, 0.0, 0.1)
    for k in range(3):
        img = np.ascontiguousarray(big[k:k + camera.height_px, k:k + camera.width_px])
        pipeline.process(img, 0.04 * k, q)
    sp = attitude_from_thrust_vector(np.array([0.1, 0.0, -11.0]), 0.1, 0.35, 1.0, 30.0)
    to_euler(mul(sp.q, q))
    slerp(q, sp.q, 0.5)
    to_euler(np.asarray((1.0, 0.0, 0.0, 0.0)))
    return time.perf_counter() - start
