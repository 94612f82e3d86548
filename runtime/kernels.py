"""Optional compiled kernels for the batched path's inner loops (issue 9): numba, when installed.

The runtime's numpy code is the reference. A kernel is a plain-Python loop over entries, compiled
by `numba <https://numba.pydata.org>`_ (``pip install "setsynth[fast]"``) with its defaults: no
``fastmath`` (no reassociation, no contraction of ``a * b + c`` into one rounding), so that every
floating-point operation is the IEEE operation the numpy code does, in the same order, and a
kernel gives the same bits (the tests compare both on random data). Without numba, or with the
environment variable ``SETSYNTH_JIT=0``, every caller takes its numpy path.

Which path a process took is :func:`path` (``"numba"`` once a kernel has run, else ``"numpy"``); the
simulator records it in the run file (``/`` attribute ``kernels``).

numba is imported only when a caller's size rule asks for a kernel (``kernels_merge.use``,
``kernels_pass.use``, ``qp._use_kernel`` — the governor's two-variable walk, per call: rent or
buy); ``safety.Evidence.step`` takes its compiled loops only once a
kernel has run (``path() == "numba"``) and never imports numba itself. Measured here (CPU): the
import ~0.14–0.22 s, numba's start at the first compiled call ~0.25–0.3 s, then ~5–20 ms per
further kernel module; compiled functions are
cached on disk (``cache=True``: compiled once per machine and after every edit of their module,
~8 s for the passes, a few seconds for the merge).
"""
from __future__ import annotations

import os
from typing import Any

_NUMBA: Any = None     # the module once imported; False: not available or disabled
_USED = False

# :func:`enabled`'s last answer, kept with what it was read from: the ``os.environ`` object, the
# value object that its own mapping (``os.environ._data``, CPython's) holds for SETSYNTH_JIT (None:
# unset) and ``_NUMBA``. Setting the variable through ``os.environ`` (``monkeypatch.setenv`` too)
# stores the new value's object there, deleting it removes it: a value object that is still the
# one kept holds the value read then (the same object; a new value is a new object), and anything
# else reads the environment afresh. Without that mapping (another Python), every call reads it.
_ENV_DATA: Any = getattr(os.environ, "_data", None)
try:
    _ENV_KEY: Any = os.environ.encodekey("SETSYNTH_JIT")     # type: ignore[attr-defined]
except AttributeError:                                        # pragma: no cover - not CPython
    _ENV_DATA = None
_ENV_OWNER = os.environ                      # the mapping object that _ENV_DATA belongs to
_LAST: tuple = (None, None, None, False)     # (os.environ, value object, _NUMBA, answer); none kept yet


def enabled() -> bool:
    """Is numba importable and not disabled (``SETSYNTH_JIT=0``)? Imports it on the first call.

    The answer is kept while ``os.environ``, the variable's value object in it and ``_NUMBA`` are
    the objects it was read with (``_LAST``): the answer of reading the variable on every call."""
    global _LAST
    last = _LAST
    if os.environ is last[0] and _NUMBA is last[2] and _ENV_DATA.get(_ENV_KEY) is last[1]:
        return last[3]
    if _ENV_DATA is None or os.environ is not _ENV_OWNER:
        return _enabled()
    v = _ENV_DATA.get(_ENV_KEY)                 # read before the answer: a change in between is seen next call
    ok = _enabled()
    _LAST = (_ENV_OWNER, v, _NUMBA, ok)
    return ok


def _enabled() -> bool:
    """:func:`enabled` read afresh (the environment variable, then the import)."""
    global _NUMBA
    if os.environ.get("SETSYNTH_JIT", "1") == "0":
        return False
    if _NUMBA is None:
        try:
            import numba
            _NUMBA = numba
        except ImportError:
            _NUMBA = False
    return _NUMBA is not False


def rent_or_buy(size: int, at_once: int, spent: int, budget: int) -> tuple[bool, int]:
    """A caller's size rule (rent or buy): take its compiled path for a call of ``size`` (cells,
    deliveries) if a kernel already ran in the process (numba's start is paid), or ``size >=
    at_once``, or the calls so far on numpy (``spent``, this one included) reached ``budget``
    (about the price of numba's start: a run never pays more than about twice the cheaper way).
    The size tests come first: below them numba is not even imported.

    Returns
    -------
    (use, spent) : the answer, and the numpy work counted after this call
    """
    if path() != "numba" and size < at_once:
        spent += int(size)
        if spent < budget:
            return False, spent
    return enabled(), spent


def path() -> str:
    """``"numba"`` if a compiled kernel ran in this process, else ``"numpy"``."""
    return "numba" if _USED else "numpy"


class Kernel:
    """A Python function compiled with ``numba.njit(cache=True)`` on its first call.

    ``Kernel(fn)(*args)`` runs the compiled function; ``Kernel(fn).py(*args)`` the plain Python one
    (slow: for tests on tiny data). Callers test :func:`enabled` first and keep a numpy path."""

    def __init__(self, fn):
        self.py = fn
        self._c = None
        self.__doc__, self.__name__ = fn.__doc__, fn.__name__

    def __call__(self, *args):
        global _USED
        if self._c is None:
            if not enabled():
                raise RuntimeError(f"kernel {self.__name__}: numba is not available (check kernels.enabled())")
            self._c = _NUMBA.njit(cache=True, nogil=True)(self.py)
        _USED = True
        return self._c(*args)


def kernel(fn) -> Kernel:
    """Decorator: see :class:`Kernel`."""
    return Kernel(fn)
