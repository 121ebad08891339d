"""numba for the filter's compiled code, imported without numba's check for a BLAS.

When numba first loads or compiles a function it imports its array maths (``numba.np.arraymath``),
which asks once whether scipy's BLAS is there by importing ``scipy.linalg.cython_blas`` - all of
scipy.linalg: 0.2-0.4 s and 20 MB of every run's start here, for code that makes no BLAS call.
The answer is used for one thing only: the inner product inside ``np.convolve`` / ``np.correlate``,
which without it is numba's plain loop (the same sums, unblocked). So that module is imported here
with the check answered "no"; the block is lifted at once, so scipy.linalg imports as usual later,
and numba's ``np.dot`` / ``np.linalg`` still find the BLAS when they are compiled (they look again).
"""

from __future__ import annotations

import sys

import numba  # noqa: F401  (numba itself first: its array maths imports from it)


def _array_maths_without_blas() -> None:
    if "numba.np.arraymath" in sys.modules:  # loaded already (numba used before us): nothing to save
        return
    blas = "scipy.linalg.cython_blas"
    held = sys.modules.get(blas)
    sys.modules[blas] = None  # an import of it raises ImportError
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        if held is None:
            del sys.modules[blas]
        else:
            sys.modules[blas] = held


_array_maths_without_blas()

from numba import from_dtype, njit, types  # noqa: E402

__all__ = ["from_dtype", "njit", "types"]
