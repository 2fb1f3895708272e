"""One place that decides how hot kernels are compiled.

The 100 Hz firmware tick and the 1 kHz physics must run far faster than real
time in Python, so small-vector kernels are compiled with numba.  Setting
``FLIGHTMATH_NOJIT=1`` runs the same functions as plain Python (for debugging
and coverage); the results are identical up to floating-point rounding.
"""
import os

if os.environ.get("FLIGHTMATH_NOJIT") == "1":
    def njit(*args, **kwargs):
        if len(args) == 1 and callable(args[0]) and not kwargs:
            return args[0]
        return lambda f: f
else:
    from numba import njit  # noqa: F401  (re-exported)

__all__ = ["njit"]
