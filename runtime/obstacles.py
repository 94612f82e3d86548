"""Convex obstacles and regions of the position space, in 2-D (polygons) and 3-D (polyhedra).

Pure geometry for the runtime (numpy and Qhull only): closest points, penetration depths and the
obstacle row of the free space (docs/method.md §5 "Free space", §7.3 (e)). An obstacle is given as
the scenario stores it: in 2-D its vertices counter-clockwise, in 3-D points whose convex hull it is.

The obstacle row of a reference r with hold set ``r + S`` (S = P Ξ_0, the tube's position
projection) is ``n·r >= h_O(n) + h_S(−n)`` for a unit n: it keeps ``r + S`` out of the interior of
O whatever n is (a support-function fact, dimension-free), so the choice of n is a matter of room
only. The most room at r is given by the n that maximises ``n·r − h_M(n)`` with ``M = O ⊕ (−S)``:
when r is outside M that maximum is ``dist(r, M)``, attained at ``n = (r − q)/‖r − q‖`` with q
the closest point of M to r (:func:`best_direction`).
"""
from __future__ import annotations

import functools

import numpy as np


@functools.lru_cache(maxsize=256)
def _hull(key: bytes, k: int, d: int):
    """Qhull data of a 3-D point set, cached by its bytes: unit facet rows (A, b) merged, and the
    boundary triangles (t, 3, 3)."""
    from scipy.spatial import ConvexHull
    V = np.frombuffer(key, dtype=float).reshape(k, d)
    h = ConvexHull(V)
    E = h.equations                                  # unit normals: n·p + c <= 0 inside
    H = np.unique(np.round(E, 12), axis=0)
    A, b = H[:, :d], -H[:, d]
    return A, b, V[h.simplices]


def hull_data(points):
    """(A (k, 3), b (k,), triangles (t, 3, 3)) of the convex hull of 3-D points (cached)."""
    V = np.ascontiguousarray(points, dtype=float)
    return _hull(V.tobytes(), V.shape[0], V.shape[1])


def halfspaces(points) -> tuple:
    """Unit-row H-form (A, b) of a convex obstacle or region (2-D vertices or 3-D points)."""
    V = np.asarray(points, float)
    if V.shape[1] == 2:
        e = np.roll(V, -1, axis=0) - V
        n = np.column_stack([e[:, 1], -e[:, 0]])
        n /= np.maximum(np.linalg.norm(n, axis=1), 1e-12)[:, None]
        b = np.sum(n * V, axis=1)
        if np.any(n @ V.mean(axis=0) > b):                     # clockwise: flip
            n, b = -n, -b
        return n, b
    A, b, _ = hull_data(V)
    return A, b


def facet_normals(points) -> np.ndarray:
    """Outward unit normals of the facets (edges in 2-D) of a convex obstacle, (k, d)."""
    return halfspaces(points)[0]


def _closest_on_triangles(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Closest point to p on each triangle of T (t, 3, 3), exactly: the plane projection when it
    falls inside the triangle, else the closest point of its three edges. Returns (t, 3)."""
    a, b, c = T[:, 0], T[:, 1], T[:, 2]
    n = np.cross(b - a, c - a)
    nn = np.maximum(np.sum(n * n, axis=1), 1e-300)
    q = p - (np.sum((p - a) * n, axis=1) / nn)[:, None] * n          # projection onto the plane
    # barycentric signs: q is inside when it is on the inner side of the three edges
    s1 = np.sum(np.cross(b - a, q - a) * n, axis=1)
    s2 = np.sum(np.cross(c - b, q - b) * n, axis=1)
    s3 = np.sum(np.cross(a - c, q - c) * n, axis=1)
    inside = (s1 >= 0) & (s2 >= 0) & (s3 >= 0)
    best = q.copy()
    dbest = np.where(inside, np.sum((q - p) ** 2, axis=1), np.inf)
    for u, v in ((a, b), (b, c), (c, a)):
        e = v - u
        t = np.clip(np.sum((p - u) * e, axis=1) / np.maximum(np.sum(e * e, axis=1), 1e-300), 0.0, 1.0)
        w = u + t[:, None] * e
        dw = np.sum((w - p) ** 2, axis=1)
        better = dw < dbest
        best[better], dbest[better] = w[better], dw[better]
    return best


def closest_point_3d(points, p):
    """Closest point of the convex hull of 3-D points to p, and whether p is inside (boundary
    included). Returns (q (3,), inside bool)."""
    A, b, T = hull_data(points)
    p = np.asarray(p, float)
    if np.all(A @ p <= b):
        return p.copy(), True
    Q = _closest_on_triangles(T, p)
    k = int(np.argmin(np.sum((Q - p) ** 2, axis=1)))
    return Q[k], False


def depth(points, P) -> np.ndarray:
    """Penetration depth of the points P (k, d) into a convex obstacle (0 outside), (k,)."""
    A, b = halfspaces(points)
    return np.maximum(-np.max(np.atleast_2d(P) @ A.T - b, axis=1), 0.0)


@functools.lru_cache(maxsize=256)
def _minkowski(key_o: bytes, key_s: bytes, d: int) -> np.ndarray:
    from scipy.spatial import ConvexHull
    O = np.frombuffer(key_o, dtype=float).reshape(-1, d)
    S = np.frombuffer(key_s, dtype=float).reshape(-1, d)
    M = (O[:, None, :] - S[None, :, :]).reshape(-1, d)
    return np.ascontiguousarray(M[ConvexHull(M).vertices])


def minkowski_points(points, S) -> np.ndarray:
    """Vertices of ``M = O ⊕ (−S)`` (O: the obstacle's points, S: the tube's position vertices),
    (k, d); cached."""
    O = np.ascontiguousarray(points, dtype=float)
    S = np.ascontiguousarray(S, dtype=float)
    return _minkowski(O.tobytes(), S.tobytes(), O.shape[1])


def best_direction(points, S, r) -> np.ndarray | None:
    """The unit n maximising ``n·r − h_M(n)`` for ``M = O ⊕ (−S)`` in 3-D: ``(r − q)/‖r − q‖`` with q
    the closest point of M to r; None when r is in M (the hold set ``r + S`` meets O)."""
    q, inside = closest_point_3d(minkowski_points(points, S), r)
    v = np.asarray(r, float) - q
    nv = float(np.linalg.norm(v))
    if inside or nv < 1e-12:
        return None
    return v / nv


def obstacle_row(points, normals, shape, r, v=None):
    """The obstacle row on a reference: unit n and offset with ``n·r' >= off`` keeping ``r' + S``
    out of the obstacle's interior (touching allowed), n the candidate with the most room at r.

    Candidates: the obstacle's facet (edge) normals, the tube's axis and diagonal directions
    (``shape.W``), the closest-point normal ``v`` and, in 3-D, the exact best direction
    (:func:`best_direction`: facet normals and the tube's directions may all miss the best plane
    when an edge of the obstacle faces an edge of the tube). In 2-D one of the edge normals of O
    or of S always separates two disjoint convex polygons.

    Parameters
    ----------
    points : ndarray, shape (k, d)
        The obstacle (2-D vertices or 3-D points).
    normals : ndarray, shape (f, d)
        Its outward facet normals (:func:`facet_normals`).
    shape : separation.Shape
        The tube's position projection S (support function, candidate directions).
    r : ndarray, shape (d,)
        Where the room is measured (the previous reference).
    v : ndarray, shape (d,), optional
        The unit normal at the closest point of O to r.

    Returns
    -------
    n : ndarray, shape (d,)
    off : float
        ``h_O(n) + h_S(−n)``, exact on the given points.
    """
    P = np.asarray(points, float)
    W0, off0, M = _fixed_candidates(P, normals, shape)
    if v is not None and P.shape[1] == 2:
        # one more candidate (2-D): its offset from one product with [P; −V] (the same bits as
        # the rows of W @ P.T and (−W) @ V.T)
        r = np.asarray(r, float)
        w = np.asarray(v, float)
        # the products on arrays (ndarray.dot: @'s bits, less overhead), the rest in Python floats:
        # the first largest room (argmax's pick: ``max`` keeps the first of equal values, ``index``
        # finds the first value equal to it), the two largest support values (max is exact) and one
        # IEEE subtraction each, as on numpy scalars
        room = (W0.dot(r) - off0).tolist()
        rb = max(room)
        vals = M.dot(w).tolist()
        k = len(P)
        hO, hS = max(vals[:k]), max(vals[k:])
        # (NaN among the values: argmax and maximum pick it, max may not; a largest value ±0: maximum
        # keeps 0.0 of (−0.0, 0.0), max the first — with BLAS sums started at +0.0 the products give
        # no −0.0, so this only guards other kernels; tests/test_agent_fast4.py)
        nan = rb + hO + hS + sum(room) + sum(vals)            # NaN when any of them is (or inf − inf)
        if hO == 0.0 or hS == 0.0 or rb == 0.0 or nan != nan:  # a signed zero or NaN: numpy's picks
            room_a = W0.dot(r) - off0
            best = int(room_a.argmax())
            va = M.dot(w)
            off = _MAX(va[:k]) + _MAX(va[k:])
            return (w, float(off)) if w.dot(r) - off > room_a[best] else (W0[best], float(off0[best]))
        off = hO + hS
        if float(w.dot(r)) - off > rb:
            return w, off
        best = room.index(rb)
        return W0[best], float(off0[best])
    W = []
    if v is not None:
        W.append(np.asarray(v, float))
    if P.shape[1] == 3:
        nb = best_direction(P, shape.hull_vertices, r)
        if nb is not None:
            W.append(nb)
    r = np.asarray(r, float)
    room = W0 @ r - off0
    best = int(room.argmax())
    if not W:
        return W0[best], float(off0[best])
    Wx = np.vstack(W)
    offx = np.max(Wx @ P.T, axis=1) + shape.support(-Wx)
    roomx = Wx @ r - offx
    k = int(np.argmax(roomx))
    if roomx[k] > room[best]:                      # the first of equal candidates, as one argmax
        return Wx[k], float(offx[k])
    return W0[best], float(off0[best])


_FIXED: dict = {}
_FIXED_ID: dict = {}
_MAX = np.maximum.reduce


def _fixed_candidates(P, normals, shape):
    """The candidates that depend on the obstacle and the tube only (facet normals, ``shape.W``)
    with their offsets ``h_O(n) + h_S(−n)``, and the stacked points ``[P; −V]`` that give any other
    candidate's offset; cached per (obstacle, shape): first by the objects themselves (the team's
    obstacle and normal arrays are the same objects at every step), else by their bytes."""
    hit = _FIXED_ID.get((id(shape), id(P), id(normals)))
    if hit is not None and hit[0] is shape and hit[1] is P and hit[2] is normals:
        return hit[3]
    Nf = np.asarray(normals, float).reshape(-1, P.shape[1])
    key = (id(shape), P.shape, P.tobytes(), Nf.tobytes())
    hit = _FIXED.get(key)
    if hit is None or hit[0] is not shape:
        W0 = np.vstack([Nf, shape.W])
        hit = (shape, W0, np.max(W0 @ P.T, axis=1) + shape.support(-W0), np.vstack([P, -shape.V]))
        if len(_FIXED) > 1024:
            _FIXED.clear()
        _FIXED[key] = hit
    if len(_FIXED_ID) > 1024:
        _FIXED_ID.clear()
    # the objects are kept in the entry, so that an id is not recycled while it is cached
    _FIXED_ID[(id(shape), id(P), id(normals))] = (shape, P, normals, (hit[1], hit[2], hit[3]))
    return hit[1], hit[2], hit[3]
