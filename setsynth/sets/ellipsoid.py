"""Ellipsoid ``{x : (x - c)ᵀ P⁻¹ (x - c) <= 1}``."""
from __future__ import annotations

import numpy as np

from ..errors import GeometryError
from ..tolerance import Tolerance, get_tolerance
from ._checks import as_matrix, as_vector, frozen


class Ellipsoid:
    """An ellipsoid ``E = {x : (x - c)ᵀ P⁻¹ (x - c) <= 1} = {c + L u : ‖u‖ <= 1}``, ``P = L Lᵀ``; immutable.

    Parameters
    ----------
    center : array_like, shape (n,)
    shape : array_like, shape (n, n)
        Symmetric positive definite shape matrix ``P`` (the CONTRACT's ``P_j``).

    Raises
    ------
    GeometryError
        Wrong shapes, non-finite entries, a non-symmetric or non-positive-definite ``shape``.
    """

    __slots__ = ("_c", "_P", "_L")

    def __init__(self, center, shape, *, tol: Tolerance | None = None):
        tol = get_tolerance(tol)
        c = as_vector(center, "center")
        P = as_matrix(shape, "shape", rows=c.size, cols=c.size)
        if not np.allclose(P, P.T, rtol=0.0, atol=tol.merge * max(1.0, np.abs(P).max())):
            raise GeometryError("shape must be symmetric")
        P = 0.5 * (P + P.T)
        try:
            L = np.linalg.cholesky(P)
        except np.linalg.LinAlgError:
            raise GeometryError("shape must be positive definite") from None
        self._c, self._P, self._L = frozen(c), frozen(P), frozen(L)

    @property
    def center(self) -> np.ndarray:
        return self._c

    @property
    def shape(self) -> np.ndarray:
        """ndarray, shape (n, n): the matrix ``P``."""
        return self._P

    @property
    def dim(self) -> int:
        return self._c.size

    def support(self, directions) -> np.ndarray:
        """``h_E(a) = a·c + sqrt(aᵀ P a)`` for each row ``a`` of ``directions`` (shape (k, n) or (n,))."""
        d = np.atleast_2d(np.asarray(directions, dtype=float))
        val = d @ self._c + np.sqrt(np.einsum("ij,jk,ik->i", d, self._P, d))
        return val if np.ndim(directions) == 2 else val[0]

    def contains(self, x, tol: Tolerance | None = None):
        """Whether point(s) lie in E (``(x-c)ᵀP⁻¹(x-c) <= 1 + tol.atol``)."""
        tol = get_tolerance(tol)
        x = np.asarray(x, dtype=float)
        z = np.linalg.solve(self._L, (x - self._c).T)
        q = np.sum(z * z, axis=0)
        return q <= 1.0 + tol.atol if x.ndim == 2 else bool(q <= 1.0 + tol.atol)

    def volume(self) -> float:
        from math import gamma, pi
        n = self.dim
        return float(pi ** (n / 2) / gamma(n / 2 + 1) * np.prod(np.diag(self._L)))

    def __repr__(self) -> str:
        return f"Ellipsoid(dim={self.dim}, center={np.round(self._c, 4).tolist()})"
