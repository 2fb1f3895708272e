"""One place that decides how hot kernels are compiled, and where they are cached.

The 100 Hz firmware tick and the 1 kHz physics must run far faster than real
time in Python, so small-vector kernels are compiled with numba.  Setting
``FLIGHTMATH_NOJIT=1`` runs the same functions as plain Python (for debugging
and coverage); the results are identical up to floating-point rounding.

Compiled kernels are cached in a user cache folder
(``$XDG_CACHE_HOME/flowland/numba``, default ``~/.cache/flowland/numba``)
rather than beside the sources, so an installed package whose folder is not
writable still caches; ``NUMBA_CACHE_DIR`` set by the user wins.  numba
compiles lazily, on a kernel's first call: a process that must be ready when
it says so calls its kernels once first (:mod:`flightmath.warmup`), and
:func:`compiled_signatures` lets it prove that nothing compiled afterwards.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path


def _default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "flowland" / "numba"


def _set_cache_dir() -> None:
    # Must run before numba is imported: numba reads its environment once.
    if "NUMBA_CACHE_DIR" in os.environ or "numba" in sys.modules:
        return
    d = _default_cache_dir()
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / f".probe-{os.getpid()}"
        probe.touch()
        probe.unlink()
    except OSError:
        return          # unwritable home: numba's own fallbacks (in-tree, then user-wide)
    os.environ["NUMBA_CACHE_DIR"] = str(d)


JIT = os.environ.get("FLIGHTMATH_NOJIT") != "1"

if not JIT:
    def njit(*args, **kwargs):
        if len(args) == 1 and callable(args[0]) and not kwargs:
            return args[0]
        return lambda f: f
else:
    _set_cache_dir()
    from numba import njit  # noqa: F401  (re-exported)

_PACKAGES = ("flightmath", "firmware_sim", "groundstation")


def compiled_signatures() -> int:
    """How many type signatures the project's loaded kernels have compiled (or
    loaded from the cache) so far: a count that must not grow once a process
    has said it is ready.  0 without numba."""
    if not JIT:
        return 0
    from numba.core.registry import CPUDispatcher
    seen: dict[int, CPUDispatcher] = {}
    for name, mod in list(sys.modules.items()):
        if mod is None or not name.startswith(_PACKAGES):
            continue
        for obj in list(vars(mod).values()):
            if isinstance(obj, CPUDispatcher):
                seen[id(obj)] = obj
    return sum(len(d.signatures) for d in seen.values())


def cache_dir() -> str | None:
    """Where compiled kernels are kept (None: numba's default beside the sources)."""
    return os.environ.get("NUMBA_CACHE_DIR") or None


__all__ = ["njit", "compiled_signatures", "cache_dir", "JIT"]
