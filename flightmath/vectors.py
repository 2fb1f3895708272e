"""Small 3-vector operators used by the observers, the flow model and physics.

``skew(x) @ y == cross(x, y)`` (thesis S(x), 2.12); ``vee`` inverts it.
``proj_perp(x) = |x|^2 I - x x^T`` is the (unnormalised) projection onto the
plane orthogonal to ``x`` used by the conditioned observer (4.3);
``proj_tangent(p) = I - p p^T`` is the unit-sphere tangent projection of the
flow model (2.37).  ``sat(x, delta) = x min(1, delta/|x|)`` (4.2).
"""
import math

import numpy as np

from ._jit import njit


@njit(cache=True)
def cross(a, b):
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@njit(cache=True)
def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True)
def norm(a):
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@njit(cache=True)
def skew(x):
    s = np.zeros((3, 3))
    s[0, 1] = -x[2]
    s[0, 2] = x[1]
    s[1, 0] = x[2]
    s[1, 2] = -x[0]
    s[2, 0] = -x[1]
    s[2, 1] = x[0]
    return s


@njit(cache=True)
def vee(s):
    """Inverse of :func:`skew` (uses the antisymmetric part)."""
    out = np.empty(3)
    out[0] = 0.5 * (s[2, 1] - s[1, 2])
    out[1] = 0.5 * (s[0, 2] - s[2, 0])
    out[2] = 0.5 * (s[1, 0] - s[0, 1])
    return out


@njit(cache=True)
def proj_perp_apply(x, v):
    """``(|x|^2 I - x x^T) v`` without forming the matrix."""
    return dot(x, x) * v - dot(x, v) * x


def proj_perp(x):
    """``|x|^2 I - x x^T`` as a matrix (4.3)."""
    x = np.asarray(x, dtype=float)
    return np.dot(x, x) * np.eye(3) - np.outer(x, x)


def proj_tangent(p):
    """``I - p p^T``: projection onto the tangent plane of the unit sphere at ``p``."""
    p = np.asarray(p, dtype=float)
    return np.eye(3) - np.outer(p, p)


@njit(cache=True)
def sat(x, delta):
    """``x min(1, delta/|x|)``: ``x`` clipped to the ball of radius ``delta``."""
    n = norm(x)
    if n <= delta:
        return x.copy()
    return x * (delta / n)
