"""The filter's compiled code, runnable compiled (numba) or as the plain Python it is written in.

Loading numba and its cached machine code costs a run's start 0.7-1 s and ~150 MB here, more
than a short log (Labyrinth's 30 s: 466 events, 0.06 s) takes to filter in plain Python. So every
function of the loop (``localization.kernel``, the models' predictions) is a :class:`Kernel`:
one body, two ways to run it -

- ``native``: compiled with numba on first use (loaded from numba's on-disk cache after the first
  run), calling the ``native`` of every other kernel it names;
- ``python``: the same body interpreted, calling the ``python`` of every other kernel; numba is
  not imported.

Both do the same IEEE operations in the same order on the same arrays (``math`` functions, glibc's
in both), so they give the same bits; ``tests/test_ekf.py`` holds them equal. Calling a kernel
directly runs ``native``. The filter picks the way: :func:`runs_compiled`.
"""

from __future__ import annotations

import functools
import sys
import types as pytypes
import warnings
from collections.abc import Callable
from typing import Any


class Kernel:
    """A function of the compiled loop; ``signature``, if given, builds its numba signature from the
    ``numba`` module (compiled eagerly on first use, so a first-class function can point at it).
    ``inline``: compiled into each caller (numba's ``inline="always"``), where arguments the caller
    passes as constants - a loop's length - become constants of the code. ``nrt=False``: compiled
    without numba's runtime (no reference counting, and so no allocation), as is every kernel it
    calls from there."""

    def __init__(
        self,
        fn: Callable,
        signature: Callable[[Any], Any] | None = None,
        inline: bool = False,
        error_model: str = "python",
        nrt: bool = True,
    ):
        self.py_func = fn
        self._nrt = nrt
        self._signature = signature
        self._inline = inline
        self._error_model = error_model
        self._native = None
        self._python = None
        functools.update_wrapper(self, fn)

    @property
    def loaded(self) -> bool:
        """Whether ``native`` is compiled (or loaded) in this process already."""
        return self._native is not None

    @property
    def python(self) -> Callable:
        if self._python is None:
            self._python = _rebound(self.py_func, lambda k: k.python)
        return self._python

    @property
    def native(self) -> Callable:
        if self._native is None:
            numba = _numba()
            fn = _rebound(self.py_func, lambda k: k.native)
            # nogil: a kernel touches no Python object, and the range rows' fixes run beside the loop.
            options = {
                "cache": True,
                "nogil": True,
                "inline": "always" if self._inline else "never",
                "error_model": self._error_model,
            }
            if not self._nrt:
                options["_nrt"] = False
            if self._signature is None:
                self._native = numba.njit(**options)(fn)
            else:
                self._native = numba.njit(self._signature(numba), **options)(fn)
        return self._native

    def __call__(self, *args):
        return self.native(*args)


# A log of fewer events runs its loop as plain Python, unless the compiled loop is loaded in this
# process already: loading numba and its cached code costs 0.7-1 s and ~150 MB here, what the
# interpreted loop (130 us an event) takes for ~6 000 events. Both give the same bits, so this
# decides only how long a run takes.
INTERPRETED_EVENTS = 3_000
_loop: list[Kernel] = []  # the filter's loop (localization.kernel.run_chunk), once it is defined


def the_loop(k: Kernel) -> Kernel:
    """Decorator: ``k`` is the filter's loop, whose being loaded makes every run compiled."""
    _loop[:] = [k]
    return k


def runs_compiled(events: int) -> bool:
    """Whether a run that has handed ``events`` events to the loop so far runs its kernels compiled."""
    return any(k.loaded for k in _loop) or events > INTERPRETED_EVENTS


def kernel(
    signature: Callable[[Any], Any] | None = None, inline: bool = False, error_model: str = "python", nrt: bool = True
) -> Callable[[Callable], Kernel]:
    """Decorator: the function as a :class:`Kernel`; ``error_model="numpy"``: a division by zero gives
    inf or NaN as numpy's does, with no test before each division (numba's own model raises)."""
    return lambda fn: Kernel(fn, signature, inline, error_model, nrt)


def _rebound(fn: Callable, pick: Callable[[Kernel], Callable]) -> Callable:
    """``fn`` with every kernel among its module's globals replaced by ``pick(kernel)``."""
    names = {n: pick(v) for n, v in fn.__globals__.items() if isinstance(v, Kernel) and n in fn.__code__.co_names}
    env = {**fn.__globals__, **names}
    out = pytypes.FunctionType(fn.__code__, env, fn.__name__, fn.__defaults__, fn.__closure__)
    out.__module__, out.__qualname__, out.__doc__ = fn.__module__, fn.__qualname__, fn.__doc__
    return out


@functools.cache
def _numba():
    """numba, with its array maths imported without its check for a BLAS.

    That module asks once whether scipy's BLAS is there by importing ``scipy.linalg.cython_blas`` -
    all of scipy.linalg: 0.2-0.4 s and 20 MB here, for code that makes no BLAS call. The answer is
    used for one thing only, the inner product inside ``np.convolve`` / ``np.correlate`` (numba's
    plain loop without it); ``np.dot`` and ``np.linalg`` look for the BLAS again when compiled.
    The block is lifted at once, so scipy.linalg imports as usual afterwards.

    The loop calls the models' predictions and the policies' stages as first-class functions, which
    numba marks experimental with a warning each time it types a call: the one feature the loop's
    contracts rest on, tested here (``tests/test_ekf.py``), so that warning alone is silenced.
    """
    import numba

    warnings.filterwarnings(
        "ignore", "First-class function type feature is experimental", numba.NumbaExperimentalFeatureWarning
    )

    if "numba.np.arraymath" not in sys.modules:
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
    return numba
