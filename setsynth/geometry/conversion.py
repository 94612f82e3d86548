"""Representation conversions with an explicit fallback chain.

Every conversion tries, in order:

1. ``qhull``      — scipy.spatial (Qhull), floating point; the result is checked
                    against the input before it is accepted;
2. ``cdd-float``  — pycddlib in floating point, vertex enumeration only, and
                    accepted only after LPs confirm no vertex and no facet was lost
                    (it raises "numerical inconsistency" on this problem family, or
                    silently loses facets: both expected, both refused);
3. ``cdd-exact``  — pycddlib over GMP rationals, the input floats converted exactly.

The path taken (the method that produced the result, and why earlier ones were
refused) is returned in a :class:`Conversion` record and collected by callers
(the synthesis stores it with every set).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError, cKDTree

from ..errors import EmptySetError, NumericalError, UnboundedSetError
from ..sets import Polytope
from ..tolerance import Tolerance, get_tolerance
from .lp import chebyshev_center

METHODS = ("qhull", "cdd-float", "cdd-exact")
# Hulls skip cddlib's float mode: on this problem family it drops facets silently (the result
# still contains every point, so no cheap check sees it), which would enlarge a set.
HULL_METHODS = ("qhull", "cdd-exact")


@dataclass
class Conversion:
    """Record of one conversion: the method that succeeded and the failures before it."""

    op: str
    method: str = ""
    refused: list[str] = field(default_factory=list)

    @property
    def path(self) -> str:
        return " -> ".join([r.split(":")[0] for r in self.refused] + [self.method])


def cluster_rows(X: np.ndarray, radius: float) -> np.ndarray:
    """Indices of one representative (the first) per cluster of rows closer than ``radius``."""
    if len(X) <= 1:
        return np.arange(len(X))
    pairs = cKDTree(X).query_pairs(radius, output_type="ndarray")
    if len(pairs) == 0:
        return np.arange(len(X))
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(X), len(X)))
    _, labels = connected_components(graph, directed=False)
    _, first = np.unique(labels, return_index=True)
    return np.sort(first)


# ----------------------------------------------------------------------------- H -> V
def _hv_qhull(P: Polytope, tol: Tolerance):
    c, r = chebyshev_center(P)
    if not r > tol.atol:
        raise EmptySetError(f"polytope is empty or not full-dimensional (Chebyshev radius {r:.3g})")
    with np.errstate(divide="ignore", invalid="ignore"):
        hs = HalfspaceIntersection(np.hstack([P.A, -P.b[:, None]]), c)
    V = hs.intersections
    if not np.all(np.isfinite(V)):
        raise UnboundedSetError("polytope is unbounded (a vertex at infinity)")
    # irredundant rows = vertices of the dual hull of the points a_i / (b_i - a_i·c)
    keep = ConvexHull(P.A / (P.b - P.A @ c)[:, None]).vertices
    return V, np.sort(keep)


def _cdd_hv(P: Polytope, exact: bool):
    import cdd
    if exact:
        import cdd.gmp as cddm
        rows = [[Fraction(float(bi))] + [Fraction(-float(a)) for a in ai] for ai, bi in zip(P.A, P.b)]
    else:
        cddm = cdd
        rows = np.hstack([P.b[:, None], -P.A]).tolist()
    mat = cddm.matrix_from_array(rows, rep_type=cdd.RepType.INEQUALITY)
    poly = cddm.polyhedron_from_matrix(mat)
    gen = cddm.copy_generators(poly)
    G = np.array([[float(v) for v in row] for row in gen.array]) if gen.array else np.zeros((0, P.dim + 1))
    if len(G) and (np.any(G[:, 0] == 0) or gen.lin_set):
        raise UnboundedSetError("polytope is unbounded (cdd found rays or lines)")
    if len(G) == 0:
        raise EmptySetError("polytope is empty")
    V = G[:, 1:] / G[:, :1]
    red = cddm.redundant_rows(cddm.matrix_from_array(rows, rep_type=cdd.RepType.INEQUALITY))
    keep = np.array(sorted(set(range(P.n_facets)) - set(red)), dtype=int)
    return V, keep


def vertices_and_facets(P: Polytope, tol: Tolerance | None = None) -> tuple[np.ndarray, np.ndarray, Conversion]:
    """Vertices of a bounded full-dimensional P and the indices of its irredundant rows.

    Returns
    -------
    V : ndarray, shape (k, n)
        Vertices, duplicates merged (``tol.merge``).
    keep : ndarray of int, shape (r,)
        Rows of P that are facets (the others are implied by them).
    record : Conversion

    Raises
    ------
    EmptySetError, UnboundedSetError
        P is empty / not full-dimensional, or unbounded.
    NumericalError
        Every method of the chain failed.
    """
    tol = get_tolerance(tol)
    rec = Conversion("h->v")
    for method in METHODS:
        try:
            if method == "qhull":
                V, keep = _hv_qhull(P, tol)
            else:
                V, keep = _cdd_hv(P, exact=(method == "cdd-exact"))
            V = V[cluster_rows(V, tol.merge * max(1.0, np.abs(V).max()))]
            _check_vertices(P, V, keep, tol)
            if method == "cdd-float":
                _verify_complete(P, V, keep, tol)
            rec.method = method
            return V, keep, rec
        except (EmptySetError, UnboundedSetError):
            raise
        except (QhullError, RuntimeError, ValueError, NumericalError, ArithmeticError) as exc:
            rec.refused.append(f"{method}: {str(exc).splitlines()[0][:120] if str(exc) else type(exc).__name__}")
    raise NumericalError(f"vertex enumeration failed on every method: {rec.refused}")


def _check_vertices(P: Polytope, V: np.ndarray, keep: np.ndarray, tol: Tolerance):
    if len(V) < P.dim + 1:
        raise NumericalError(f"only {len(V)} vertices for a {P.dim}-D polytope")
    if not np.all(np.isfinite(V)):
        raise NumericalError("non-finite vertex")
    scale = max(1.0, np.abs(P.b).max())
    worst = float(np.max(V @ P.A.T - P.b))
    if worst > tol.merge * scale:
        raise NumericalError(f"vertex violates a constraint by {worst:.3g}")
    if len(keep) < P.dim + 1:
        raise NumericalError(f"only {len(keep)} facets kept for a {P.dim}-D polytope")


def _verify_complete(P: Polytope, V: np.ndarray, keep: np.ndarray, tol: Tolerance):
    """Refuse a float result that drops a vertex or a facet (cddlib in float mode can, silently).

    Every removed row must be implied by the kept ones, and P must lie inside conv(V): both by LPs.
    """
    from .lp import _HighsLP
    scale = max(1.0, np.abs(P.b).max())
    lp = _HighsLP(P.A[keep], P.b[keep])
    for i in np.setdiff1d(np.arange(P.n_facets), keep):
        st, val, _ = lp.maximize(P.A[i])
        if st != "optimal" or val > P.b[i] + tol.merge * scale:
            raise NumericalError(f"row {i} was dropped but is not redundant")
    eq = np.unique(np.round(ConvexHull(V).equations, 12), axis=0)
    full = _HighsLP(P.A, P.b)
    for g in eq:
        st, val, _ = full.maximize(g[:-1])
        if st != "optimal" or val + g[-1] > tol.merge * scale:
            raise NumericalError("vertex enumeration missed a vertex")


# ----------------------------------------------------------------------------- V -> H
def _vh_qhull(V: np.ndarray, tol: Tolerance):
    hull = ConvexHull(V)
    eq = hull.equations  # n·x + off <= 0, unit normals
    return eq[:, :-1], -eq[:, -1], V[hull.vertices]


def _cdd_vh(V: np.ndarray, exact: bool):
    import cdd
    if exact:
        import cdd.gmp as cddm
        rows = [[Fraction(1)] + [Fraction(float(x)) for x in v] for v in V]
    else:
        cddm = cdd
        rows = np.hstack([np.ones((len(V), 1)), V]).tolist()
    mat = cddm.matrix_from_array(rows, rep_type=cdd.RepType.GENERATOR)
    poly = cddm.polyhedron_from_matrix(mat)
    ineq = cddm.copy_inequalities(poly)
    H = np.array([[float(v) for v in row] for row in ineq.array])
    if ineq.lin_set:
        raise NumericalError("point set is not full-dimensional")
    return -H[:, 1:], H[:, 0]


def hull(V, tol: Tolerance | None = None) -> tuple[Polytope, Conversion]:
    """Minimal H-representation of the convex hull of points ``V`` (shape (k, n)).

    Coplanar simplicial facets from Qhull are merged, so the result has one row
    per facet.

    Raises
    ------
    EmptySetError
        The points do not span a full-dimensional set.
    NumericalError
        Every method of the chain failed.
    """
    tol = get_tolerance(tol)
    V = np.asarray(V, dtype=float)
    scale = max(1.0, np.abs(V).max())
    if len(V) <= V.shape[1] or np.linalg.matrix_rank(V[1:] - V[0], tol=tol.merge * scale) < V.shape[1]:
        raise EmptySetError("points do not span a full-dimensional hull")
    rec = Conversion("v->h")
    for method in HULL_METHODS:
        try:
            if method == "qhull":
                A, b, Vh = _vh_qhull(V, tol)
            else:
                A, b = _cdd_vh(V, exact=(method == "cdd-exact"))
            nrm = np.linalg.norm(A, axis=1)
            A, b = A / nrm[:, None], b / nrm
            H = np.hstack([A, b[:, None] / scale])
            # Qhull's simplicial facets of one facet agree to rounding: a cheap exact pass, then a
            # tolerance pass on the few rows left
            _, first = np.unique(np.round(H, 9), axis=0, return_index=True)
            keep = first[cluster_rows(H[first], tol.merge * 10)]
            A, b = A[keep], b[keep]
            worst = float(np.max(A @ Vh.T - b[:, None])) if method == "qhull" else float(np.max(A @ V.T - b[:, None]))
            if worst > tol.merge * scale:
                raise NumericalError(f"hull facet violated by a point by {worst:.3g}")
            rec.method = method
            return Polytope(A, b), rec
        except (QhullError, RuntimeError, ValueError, NumericalError, ArithmeticError) as exc:
            rec.refused.append(f"{method}: {str(exc).splitlines()[0][:120] if str(exc) else type(exc).__name__}")
    raise NumericalError(f"convex hull failed on every method: {rec.refused}")
