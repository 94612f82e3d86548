"""The one tolerance object of setsynth.

Every numerical comparison in the geometry engine, the synthesis and the
certificates resolves its thresholds from a :class:`Tolerance` at call time:
either the one passed explicitly (``tol=``) or the current default, which
:func:`use_tolerance` changes for a ``with`` block. Nothing is frozen at
import time.
"""
from __future__ import annotations

import contextlib
import contextvars
from dataclasses import dataclass, replace


@dataclass(frozen=True)
class Tolerance:
    """Numerical thresholds.

    Parameters
    ----------
    atol : float
        Absolute feasibility tolerance on a (unit-normal) constraint residual,
        ``a·x - b <= atol`` counts as satisfied. Metres/state units.
    rtol : float
        Relative tolerance, scaled by ``max(1, |b|)``, added to ``atol`` when
        comparing support values with offsets.
    ztol : float
        Magnitudes below this are zero (row norms, pivots, radii).
    merge : float
        Two vertices, or two unit facet normals with their offsets, closer
        than this are the same.
    cert : float
        Largest residual a certificate may show and still pass.
    """

    atol: float = 1e-9
    rtol: float = 1e-9
    ztol: float = 1e-12
    merge: float = 1e-7
    cert: float = 1e-6

    def slack(self, b: float = 0.0) -> float:
        """Allowed violation of ``a·x <= b`` for an offset of size ``b``."""
        return self.atol + self.rtol * max(1.0, abs(float(b)))

    def with_(self, **changes) -> "Tolerance":
        """A copy with some fields changed."""
        return replace(self, **changes)


DEFAULT = Tolerance()
_current: contextvars.ContextVar[Tolerance] = contextvars.ContextVar("setsynth_tolerance", default=DEFAULT)


def get_tolerance(tol: Tolerance | None = None) -> Tolerance:
    """Resolve the tolerance to use: ``tol`` if given, else the current default."""
    return tol if tol is not None else _current.get()


@contextlib.contextmanager
def use_tolerance(tol: Tolerance):
    """Make ``tol`` the default inside a ``with`` block."""
    if not isinstance(tol, Tolerance):
        raise TypeError(f"use_tolerance expects a Tolerance, got {type(tol).__name__}")
    token = _current.set(tol)
    try:
        yield tol
    finally:
        _current.reset(token)
