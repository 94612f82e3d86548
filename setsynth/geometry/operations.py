"""Operations on sets, as free functions. None modifies its operands.

Conventions: ``P``, ``Q`` are :class:`~setsynth.sets.Polytope`; ``Z`` a
:class:`~setsynth.sets.Zonotope`; ``E`` an :class:`~setsynth.sets.Ellipsoid`.
Functions that run a representation conversion accept ``log``, a list that
receives the :class:`~setsynth.geometry.conversion.Conversion` records
(the fallback path taken).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull

from ..errors import EmptySetError, GeometryError, NumericalError
from ..sets import Ellipsoid, Polytope, Zonotope
from ..sets._checks import as_matrix, as_vector
from ..tolerance import Tolerance, get_tolerance
from . import lp
from .conversion import Conversion, hull, vertices_and_facets


def _record(log, rec: Conversion):
    if log is not None:
        log.append(rec)


def _support_any(S, directions) -> np.ndarray:
    if isinstance(S, Polytope):
        return lp.support(S, directions)
    if isinstance(S, (Zonotope, Ellipsoid)):
        return S.support(directions)
    raise GeometryError(f"expected a Polytope, Zonotope or Ellipsoid, got {type(S).__name__}")


def support(S, directions) -> np.ndarray:
    """Support function of a Polytope (LP), Zonotope or Ellipsoid (closed form)."""
    return _support_any(S, directions)


def _same_dim(P, Q, what: str):
    if P.dim != Q.dim:
        raise GeometryError(f"{what}: dimensions differ ({P.dim} vs {Q.dim})")


# ------------------------------------------------------------------ conversions
def vertices(P: Polytope, tol: Tolerance | None = None, log=None) -> np.ndarray:
    """Vertices of a bounded, full-dimensional polytope, shape (k, n)."""
    V, _, rec = vertices_and_facets(P, tol)
    _record(log, rec)
    return V


def minimal(P: Polytope, tol: Tolerance | None = None, log=None, *, return_vertices: bool = False,
            verify: bool = True):
    """Minimal H-representation of P (redundant rows removed; P itself unchanged).

    The candidate rows come from the conversion chain (Qhull's dual hull first);
    with ``verify`` (the default) every removed row that is not dominated by a
    kept parallel row is then re-checked by an LP over the kept rows, so a
    wrong removal (which would enlarge the set) cannot go through. The
    synthesis turns ``verify`` off for speed because its sets are certified
    afterwards by independent LPs (:mod:`setsynth.certify`).

    Returns
    -------
    Polytope, or (Polytope, ndarray shape (k, n)) with ``return_vertices``.
    """
    tol = get_tolerance(tol)
    V, keep, rec = vertices_and_facets(P, tol)
    _record(log, rec)
    removed = np.setdiff1d(np.arange(P.n_facets), keep)
    A, b = P.A[keep], P.b[keep]
    if verify and removed.size:
        # dominated: a kept row with the same normal and a tighter offset
        cos = P.A[removed] @ A.T
        dom = np.any((cos > 1.0 - tol.merge) & (b[None, :] <= P.b[removed][:, None] + tol.slack()), axis=1)
        check = removed[~dom]
        if check.size:
            solver = lp._HighsLP(A, b)
            for i in check:
                st, val, _ = solver.maximize(P.A[i])
                if st != "optimal" or val > P.b[i] + tol.slack(P.b[i]):
                    raise NumericalError(f"redundancy removal dropped row {i}, which is not redundant "
                                         f"(support {val:.6g} > offset {P.b[i]:.6g})")
    Pm = Polytope(A, b)
    return (Pm, V) if return_vertices else Pm


# ------------------------------------------------------------------ maps
def preimage(P: Polytope, M, c=None) -> Polytope:
    """``{x : M x + c ∈ P}`` (exact, any M of shape (P.dim, k))."""
    M = as_matrix(M, "M", rows=P.dim)
    c = np.zeros(P.dim) if c is None else as_vector(c, "c", size=P.dim)
    return Polytope(P.A @ M, P.b - P.A @ c)


def affine_image(P: Polytope, M, c=None, tol: Tolerance | None = None, log=None) -> Polytope:
    """``{M x + c : x ∈ P}``.

    Exact in H-form for an invertible square M; otherwise through the vertices
    (the image must then be full-dimensional in the target space).
    """
    tol = get_tolerance(tol)
    M = as_matrix(M, "M", cols=P.dim)
    c = np.zeros(M.shape[0]) if c is None else as_vector(c, "c", size=M.shape[0])
    if M.shape[0] == M.shape[1] and np.linalg.cond(M) < 1.0 / max(tol.merge, 1e-15):
        Minv = np.linalg.inv(M)
        return Polytope(P.A @ Minv, P.b + P.A @ Minv @ c)
    V = vertices(P, tol, log)
    H, rec = hull(V @ M.T + c, tol)
    _record(log, rec)
    return H


def translate(P: Polytope, c) -> Polytope:
    """``P + c``."""
    c = as_vector(c, "c", size=P.dim)
    return Polytope(P.A, P.b + P.A @ c)


# ------------------------------------------------------------------ set algebra
def intersection(P: Polytope, Q: Polytope) -> Polytope:
    """``P ∩ Q`` (rows stacked; call :func:`minimal` to remove redundancy)."""
    _same_dim(P, Q, "intersection")
    return Polytope(np.vstack([P.A, Q.A]), np.concatenate([P.b, Q.b]))


def pontryagin_diff(P: Polytope, W) -> Polytope:
    """``P ⊖ W = {x : x + W ⊆ P}`` by support functions: rows ``a_i·x <= b_i − h_W(a_i)``.

    Exact for any convex W (Polytope, Zonotope, Ellipsoid); closed form for
    zonotopes (boxes) and ellipsoids. The result may have redundant rows.
    """
    _same_dim(P, W, "pontryagin_diff")
    return Polytope(P.A, P.b - _support_any(W, P.A))


def minkowski_sum(P: Polytope, Q, tol: Tolerance | None = None, log=None) -> Polytope:
    """``P ⊕ Q`` for a bounded Polytope P and a bounded Polytope or Zonotope Q.

    Computed as the hull of all vertex sums (minimal H-representation). Vertex enumeration merges
    vertices closer than ``tol.merge``, so for a P (or polytope Q) with edges that short the hull
    of the sums would cut slivers of P ⊕ Q off (measured: 1.8e-7 beyond a 10-facet P whose corner
    edges are 2e-7 long). When some facet of an operand holds fewer than ``dim`` of its enumerated
    vertices (within ``ztol`` of the scale: vertices were merged), its vertices are enumerated again
    with merging at ``ztol`` (rounding) only; every other sum keeps its bits (the reference
    mission's families and runs are unchanged).
    """
    _same_dim(P, Q, "minkowski_sum")
    tol = get_tolerance(tol)
    VP = vertices(P, tol, log)
    if _cut(P, VP, tol):                      # vertices merged: enumerate them again, merged to rounding
        VP = vertices(P, tol.with_(merge=tol.ztol), log)
    if isinstance(Q, Zonotope):
        VQ = Q.vertices()
    else:
        VQ = vertices(Q, tol, log)
        if _cut(Q, VQ, tol):
            VQ = vertices(Q, tol.with_(merge=tol.ztol), log)
    S = (VP[:, None, :] + VQ[None, :, :]).reshape(-1, P.dim)
    H, rec = hull(S, tol)
    _record(log, rec)
    return H


def _cut(P: Polytope, V, tol: Tolerance) -> bool:
    """Whether the enumerated vertices ``V`` of P may have lost some (merged): a facet of a
    full-dimensional polytope holds at least ``dim`` vertices, so one holding fewer (within ``ztol``
    of the scale) means vertices near it were merged."""
    scale = max(1.0, float(np.abs(V).max()))
    on = (P.b[:, None] - P.A @ V.T) <= tol.ztol * scale
    return bool(np.any(on.sum(axis=1) < P.dim))


# ------------------------------------------------------------------ containment
def contains_polytope(outer: Polytope, inner: Polytope, tol: Tolerance | None = None) -> bool:
    """``inner ⊆ outer``, by the support function of ``inner`` along the rows of ``outer``."""
    _same_dim(outer, inner, "contains_polytope")
    tol = get_tolerance(tol)
    try:
        h = lp.support(inner, outer.A)
    except EmptySetError:
        return True
    return bool(np.all(h <= outer.b + tol.atol + tol.rtol * np.maximum(1.0, np.abs(outer.b))))


def contains_ellipsoid(P: Polytope, E: Ellipsoid, tol: Tolerance | None = None) -> bool:
    """``E ⊆ P``: ``a_i·c + sqrt(a_iᵀ S a_i) <= b_i`` for every row."""
    _same_dim(P, E, "contains_ellipsoid")
    tol = get_tolerance(tol)
    return bool(np.all(E.support(P.A) <= P.b + tol.atol + tol.rtol * np.maximum(1.0, np.abs(P.b))))


def equal(P: Polytope, Q: Polytope, tol: Tolerance | None = None) -> bool:
    """Set equality, by mutual containment."""
    return contains_polytope(P, Q, tol) and contains_polytope(Q, P, tol)


def ball_inside(P: Polytope, center, radius: float, tol: Tolerance | None = None) -> bool:
    """Whether the Euclidean ball ``B(center, radius)`` lies in P (rows are unit-norm)."""
    tol = get_tolerance(tol)
    c = as_vector(center, "center", size=P.dim)
    return bool(np.all(P.A @ c + radius <= P.b + tol.slack()))


def depth(P: Polytope, x) -> float:
    """Signed distance of x to the boundary of P: ``min_i (b_i − a_i·x)`` (positive inside)."""
    x = as_vector(x, "x", size=P.dim)
    return float(np.min(P.b - P.A @ x))


# ------------------------------------------------------------------ measures, plots
def volume(P: Polytope, tol: Tolerance | None = None, log=None) -> float:
    """Volume (Lebesgue measure) of a bounded polytope; 0 when empty or flat."""
    try:
        V = vertices(P, tol, log)
    except EmptySetError:
        return 0.0
    return float(ConvexHull(V).volume)


def projection(P: Polytope, dims, tol: Tolerance | None = None, log=None) -> Polytope:
    """Projection of P onto the coordinates ``dims`` (exact, through the vertices)."""
    dims = list(dims)
    V = vertices(P, tol, log)[:, dims]
    H, rec = hull(V, tol)
    _record(log, rec)
    return H


def slice_(P: Polytope, dims, point) -> Polytope:
    """``{y : x ∈ P, x[dims] = y, x[others] = point[others]}`` (may be empty)."""
    dims = list(dims)
    point = as_vector(point, "point", size=P.dim)
    others = [i for i in range(P.dim) if i not in dims]
    return Polytope(P.A[:, dims], P.b - P.A[:, others] @ point[others])


def polygon(P: Polytope, tol: Tolerance | None = None) -> np.ndarray:
    """Vertices of a 2-D polytope in counter-clockwise order (for plotting), shape (k, 2)."""
    if P.dim != 2:
        raise GeometryError(f"polygon needs a 2-D polytope, got dim {P.dim}")
    V = vertices(P, tol)
    c = V.mean(axis=0)
    return V[np.argsort(np.arctan2(V[:, 1] - c[1], V[:, 0] - c[0]))]
