"""Zonotope ``{c + G ξ : ‖ξ‖∞ <= 1}``: boxes and their linear images (B_d D, B U)."""
from __future__ import annotations

import itertools

import numpy as np

from ._checks import as_matrix, as_vector, frozen


class Zonotope:
    """``Z = {c + G ξ : ξ ∈ [-1, 1]^k}``; immutable. Support function in closed form.

    Parameters
    ----------
    center : array_like, shape (n,)
    generators : array_like, shape (n, k)
    """

    __slots__ = ("_c", "_G")

    def __init__(self, center, generators):
        c = as_vector(center, "center")
        G = as_matrix(generators, "generators", rows=c.size)
        self._c, self._G = frozen(c), frozen(G)

    @classmethod
    def box(cls, half_widths, center=None) -> "Zonotope":
        """The box ``{x : |x_i - c_i| <= half_widths_i}``."""
        h = as_vector(half_widths, "half_widths")
        c = np.zeros_like(h) if center is None else as_vector(center, "center", size=h.size)
        return cls(c, np.diag(h))

    def linear_image(self, M) -> "Zonotope":
        """``M Z`` (exact)."""
        M = as_matrix(M, "M", cols=self.dim)
        return Zonotope(M @ self._c, M @ self._G)

    @property
    def center(self) -> np.ndarray:
        return self._c

    @property
    def generators(self) -> np.ndarray:
        return self._G

    @property
    def dim(self) -> int:
        return self._c.size

    def support(self, directions) -> np.ndarray:
        """``h_Z(a) = a·c + Σ_k |a·g_k|`` for each row of ``directions``."""
        d = np.atleast_2d(np.asarray(directions, dtype=float))
        val = d @ self._c + np.abs(d @ self._G).sum(axis=1)
        return val if np.ndim(directions) == 2 else val[0]

    def vertices(self) -> np.ndarray:
        """All ``2^k`` sign combinations ``c + G s`` (a superset of the vertices; k small)."""
        k = self._G.shape[1]
        signs = np.array(list(itertools.product((-1.0, 1.0), repeat=k)), dtype=float).reshape(2 ** k, k)
        return self._c + signs @ self._G.T

    def __repr__(self) -> str:
        return f"Zonotope(dim={self.dim}, n_generators={self._G.shape[1]})"
