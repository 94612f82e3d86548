"""H-polytope ``{x : A x <= b}`` with unit-norm rows."""
from __future__ import annotations

import numpy as np

from ..errors import GeometryError
from ..tolerance import Tolerance, get_tolerance
from ._checks import as_matrix, as_vector, frozen


class Polytope:
    """A polyhedron in halfspace form, ``P = {x : A x <= b}``; immutable.

    Rows are scaled to unit Euclidean norm on construction, so ``b_i`` is the
    signed distance of facet ``i`` from the origin and residuals are in state
    units. Rows whose normal is (numerically) zero are dropped when they hold
    for every ``x`` (``b_i >= 0``) and make the set empty otherwise; the set
    then keeps one infeasible row ``0·x <= -1`` so that emptiness stays visible.

    The constructor does not remove redundant rows, nor check boundedness or
    emptiness: those cost LPs and are explicit operations
    (:func:`setsynth.geometry.minimal`, :func:`~setsynth.geometry.is_bounded`,
    :func:`~setsynth.geometry.is_empty`). No property enumerates vertices.

    Parameters
    ----------
    A : array_like, shape (m, n)
    b : array_like, shape (m,)
    tol : Tolerance, optional

    Raises
    ------
    GeometryError
        Wrong shapes, or non-finite entries.

    Examples
    --------
    >>> P = Polytope.box([-1, -1], [1, 1])
    >>> P.n_facets, P.dim
    (4, 2)
    >>> P.contains([0.5, 1.0])
    True
    """

    __slots__ = ("_A", "_b", "_trivially_empty")

    def __init__(self, A, b, *, tol: Tolerance | None = None):
        tol = get_tolerance(tol)
        A = as_matrix(A, "A")
        b = as_vector(b, "b", size=A.shape[0])
        if A.shape[1] == 0:
            raise GeometryError("A must have at least one column, got shape (m, 0)")
        norms = np.linalg.norm(A, axis=1)
        zero = norms <= tol.ztol
        empty = bool(np.any(b[zero] < -tol.atol))
        keep = ~zero
        A, b, norms = A[keep], b[keep], norms[keep]
        A = A / norms[:, None]
        b = b / norms
        if empty:
            A = np.vstack([A, np.zeros((1, A.shape[1]))]) if A.size else np.zeros((1, A.shape[1]))
            b = np.append(b, -1.0)
        self._A = frozen(A)
        self._b = frozen(b)
        self._trivially_empty = empty

    # --- constructors -------------------------------------------------
    @classmethod
    def box(cls, lower, upper) -> "Polytope":
        """The box ``{x : lower <= x <= upper}``."""
        lo = as_vector(lower, "lower")
        hi = as_vector(upper, "upper", size=lo.size)
        if np.any(hi < lo):
            raise GeometryError(f"box upper must be >= lower, got lower={lo.tolist()} upper={hi.tolist()}")
        eye = np.eye(lo.size)
        return cls(np.vstack([eye, -eye]), np.concatenate([hi, -lo]))

    @classmethod
    def symmetric_box(cls, half_widths) -> "Polytope":
        """The box ``{x : |x_i| <= half_widths_i}``."""
        h = as_vector(half_widths, "half_widths")
        return cls.box(-h, h)

    # --- data ----------------------------------------------------------
    @property
    def A(self) -> np.ndarray:
        """ndarray, shape (m, n): unit facet normals (read-only)."""
        return self._A

    @property
    def b(self) -> np.ndarray:
        """ndarray, shape (m,): facet offsets (read-only)."""
        return self._b

    @property
    def dim(self) -> int:
        return self._A.shape[1]

    @property
    def n_facets(self) -> int:
        return self._A.shape[0]

    @property
    def trivially_empty(self) -> bool:
        """True when a zero-normal row already proves the set empty."""
        return self._trivially_empty

    # --- cheap queries -------------------------------------------------
    def residual(self, x) -> np.ndarray:
        """Constraint residuals ``A x - b``; shape (m,) for x of shape (n,), (k, m) for (k, n)."""
        x = np.asarray(x, dtype=float)
        if x.shape[-1] != self.dim:
            raise GeometryError(f"point must have {self.dim} coordinates, got shape {x.shape}")
        return x @ self._A.T - self._b

    def contains(self, x, tol: Tolerance | None = None):
        """Whether point(s) ``x`` lie in P (within ``tol.slack``). Array of bools for a (k, n) input."""
        tol = get_tolerance(tol)
        r = self.residual(x)
        ok = r <= tol.atol + tol.rtol * np.maximum(1.0, np.abs(self._b))
        return bool(np.all(ok)) if r.ndim == 1 else np.all(ok, axis=1)

    def __repr__(self) -> str:
        return f"Polytope(dim={self.dim}, n_facets={self.n_facets})"

    def __eq__(self, other):  # identity of data, not of sets (set equality is geometry.equal)
        return (isinstance(other, Polytope) and self._A.shape == other._A.shape
                and np.array_equal(self._A, other._A) and np.array_equal(self._b, other._b))

    __hash__ = None
