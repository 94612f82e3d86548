"""Exception hierarchy of setsynth (all subclass builtins)."""
from __future__ import annotations


class SetsynthError(Exception):
    """Base class of every error setsynth raises on purpose."""


class GeometryError(SetsynthError, ValueError):
    """An operation got a set it cannot work on (wrong shape, NaN, empty, unbounded)."""


class FacetBoundError(GeometryError):
    """A family set cannot be kept within ``corridors[].max_facets``."""


class EmptySetError(GeometryError):
    """A set that must be non-empty (or full-dimensional) is not."""


class RegionBoxError(EmptySetError):
    """No frame-aligned box fits in a corridor's region around its exit and entrance."""


class UnboundedSetError(GeometryError):
    """A set that must be bounded is not."""


class NumericalError(SetsynthError, ArithmeticError):
    """Every numerical fallback failed (Qhull, cddlib float, cddlib exact)."""


class InfeasibleError(SetsynthError, RuntimeError):
    """An optimisation problem that must be feasible is not."""


class ScenarioError(SetsynthError, ValueError):
    """A scenario file is invalid. ``str(err)`` is one line naming file, place and problem."""

    def __init__(self, message: str, *, file: str | None = None, line: int | None = None, key: str | None = None):
        self.file, self.line, self.key, self.reason = file, line, key, message
        where = file or "<scenario>"
        if line is not None:
            where += f":{line}"
        if key:
            where += f": {key}"
        super().__init__(f"{where}: {message}")


class StoreError(SetsynthError, ValueError):
    """An HDF5 file is unreadable, corrupt, or not a setsynth file of the expected kind."""


class CertificateError(SetsynthError, RuntimeError):
    """A set failed its certificate: it must not be used."""


class OutputPathError(SetsynthError, ValueError):
    """An output path cannot be written (a directory, a missing or read-only folder). Checked
    before any long work; ``str(err)`` is one line naming the path."""


class MissingDependencyError(SetsynthError, ImportError):
    """An optional library that this operation needs is not installed; the message says what to
    install."""
