"""Compile (or load from the cache) the shared kernels before a process says it is ready.

numba compiles a kernel on its first call for each argument type: on a cold
cache that is seconds, and a loop that meets it mid-flight stalls.  Each
process calls its kernels here once, with the argument types it flies with
(C-contiguous float64 arrays, float scalars, and the 4-tuples MAVLink
messages hand over), then reads :func:`flightmath._jit.compiled_signatures`
after the flight to prove nothing compiled late.
"""
from __future__ import annotations

import numpy as np

from . import quaternion as quat
from . import vectors as vec


def compile_shared_kernels() -> None:
    q = np.array([1.0, 0.0, 0.0, 0.0])
    q_ro = q.copy()
    q_ro.setflags(write=False)          # views of received buffers are read-only
    v = np.array([0.1, -0.2, 0.3])
    for qq in (q, q_ro):
        quat.mul(qq, qq)
        quat.conj(qq)
        quat.inv(qq)
        quat.normalize(qq)
        quat.canonical(qq)
        quat.rotate(qq, v)
        quat.rotate_inv(qq, v)
        quat.to_rotvec(qq)
        quat.integrate(qq, v, 0.01)
        quat.to_matrix(qq)
        quat.to_euler(qq)
        quat.error_vector(qq, qq)
    quat.mul(q, q_ro)
    quat.mul(q_ro, q)
    quat.from_rotvec(v)
    quat.from_matrix(np.eye(3))
    quat.from_euler(0.0, 0.0, 0.0)
    vec.cross(v, v)
    vec.dot(v, v)
    vec.norm(v)
    vec.skew(v)
    vec.vee(np.eye(3))
    vec.proj_perp_apply(v, v)
    vec.sat(v, 1.0)
