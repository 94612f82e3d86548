"""Separation rows: pure functions from references and disks to linear constraints (docs/method.md §7).

Every UAV ``i`` keeps its positions in ``r_i + P Ξ_0`` (its tube; ``P Ξ_0`` is the position
projection of the grid's RPI set, the same for every UAV). A unit vector ``n`` separates two tubes
with a gap of at least ``n·(r_i − r_j) − σ(n)``, where ``σ(n) = h(n) + h(−n)`` is the width of
``P Ξ_0`` along ``n`` (``h`` its support function). The other UAV's reference is only known to lie
in the disk ``B(c_j, δ a_j)``; so the row

    n·(r_i − c_j) >= σ(n) + α_min + δ a_j + μ                                   (C)

certifies ``‖p_i − p_j‖ >= n·(p_i − p_j) >= α_min`` at the next step whatever ``j`` does (μ is the
numerical margin of :data:`MARGIN`).

Arithmetic (issue 9, the batched path): every function here computes each row from that row's
data alone, with elementwise products and sums over the small trailing axis in index order
(:func:`rowdot`), never a BLAS product: a row's value is then the same bit for bit whether it is
computed alone, with the rows of one agent, or with those of the whole team (``X @ W.T`` may round
differently with the number of rows). ``r0``/``r`` may be one point (d,) or one per row (k, d).
"""
from __future__ import annotations

import itertools
import math

import numpy as np

#: numerical margin (m) added to every certified row: larger than the QP solvers' feasibility
#: tolerance, so that an accepted solution meets the exact row with room to spare.
MARGIN = 1e-6


def isclose(a, b) -> np.ndarray:
    """``np.isclose(a, b)`` (rtol 1e-5, atol 1e-8) for finite arrays, elementwise: the same booleans
    (numpy's own formula ``|a − b| <= atol + rtol |b|``) without its per-call overhead."""
    return np.abs(a - b) <= 1e-8 + 1e-5 * np.abs(b)


def rowdot(X, Y) -> np.ndarray:
    """``Σ_i X[..., i] Y[..., i]`` (broadcast), summed in index order: (...,).

    Each element depends only on its own operands (no BLAS blocking, no pairwise summation), so the
    result does not depend on how many rows are computed at once.
    """
    X, Y = np.asarray(X, float), np.asarray(Y, float)
    s = X[..., 0] * Y[..., 0]
    for i in range(1, max(X.shape[-1], Y.shape[-1])):
        s += X[..., i] * Y[..., i]
    return s


def rownorm(X) -> np.ndarray:
    """Euclidean norm over the last axis, ``sqrt(rowdot(X, X))``: (...,)."""
    return np.sqrt(rowdot(X, X))


def candidate_directions(d: int) -> np.ndarray:
    """Unit vectors tried as separating directions: the axes, face and space diagonals, (k, d)."""
    W = np.array([w for w in itertools.product((-1, 0, 1), repeat=d) if any(w)], float)
    return W / rownorm(W)[:, None]


class Shape:
    """Support data of the tube cross-section ``P Ξ_0`` (given by the position parts of its vertices).

    Parameters
    ----------
    V : ndarray (k, d)
        Positions of the vertices of Ξ_0 (a superset of the vertices of ``P Ξ_0``).
    """

    def __init__(self, V):
        self.V = np.asarray(V, float)
        self.d = self.V.shape[1]
        self.radius = float(np.max(np.linalg.norm(self.V, axis=1)))
        #: σ_max: the diameter of P Ξ_0 (max over all unit n of σ(n)), used by the "no row" case of §7.3
        self.diameter = float(np.max(np.linalg.norm(self.V[:, None] - self.V[None], axis=2)))
        #: the vertices of P Ξ_0 itself (Qhull; all the points when they do not span a full hull)
        self.hull_vertices = self.V
        if self.d >= 2 and len(self.V) > self.d:
            from scipy.spatial import ConvexHull, QhullError
            try:
                self.hull_vertices = np.ascontiguousarray(self.V[ConvexHull(self.V).vertices])
            except QhullError:
                pass
        self.W = candidate_directions(self.d)
        self.sigW = self.width(self.W)

    def support(self, N) -> np.ndarray:
        """h(n) for each row n of N (k, d) -> (k,). (A matrix product: for the per-agent callers —
        governor, slots, obstacles — not used by the rows (C) and bounds, which use :meth:`width`.)"""
        return np.max(np.atleast_2d(N) @ self.hull_vertices.T, axis=1)

    def width(self, N) -> np.ndarray:
        """σ(n) = h(n) + h(−n) for each row of N -> (k,), row by row (:func:`rowdot`; the max and min
        over the vertices are exact, so taking them vertex by vertex or along an axis is the same)."""
        V = self.hull_vertices
        N = np.atleast_2d(N)
        if len(V) > 16 or len(N) * len(V) <= 4096:   # few rows (one agent's): one broadcast product
            P = self._project(N)
            return P.max(axis=1) - P.min(axis=1)
        hi = rowdot(N, V[0])
        lo = hi.copy()
        for v in V[1:]:
            p = rowdot(N, v)
            np.maximum(hi, p, out=hi)
            np.minimum(lo, p, out=lo)
        return hi - lo

    def _project(self, N) -> np.ndarray:
        """n·v for each row n of N and each vertex v: (k, |V|), row by row (:func:`rowdot`)."""
        V = self.hull_vertices
        return rowdot(np.atleast_2d(N)[:, None, :], V[None, :, :])


#: up to this many rows, :func:`certify_rows` and :func:`bounds` compute row by row on Python floats
#: (:func:`certify_list`, :func:`bounds_list`): the same IEEE operations in the same order as the
#: numpy code (products summed coordinate by coordinate in index order, ``math.sqrt`` and
#: ``np.sqrt`` both correctly rounded, exact maxima and minima), so the same bits, without numpy's
#: per-call overhead (tens of calls of 1–3 µs each). Measured (2-D, a box, CPU µs per call, Python /
#: numpy, loaded machine): 2 rows 14 / 100, 6 rows 51 / 103, 12 rows 101 / 125, 24 rows 175 / 137
SMALL = 16


def _lists(shape: Shape):
    """``shape``'s hull vertices, candidate directions and their widths as Python floats (tuples),
    made once per shape (again if its arrays were replaced)."""
    return _cache(shape)[2:5]


def _cache(shape: Shape) -> tuple:
    """``(V, W, V as tuples, W as tuples, σ(W) list, the tuples (w_0, ..., w_{d-1}, σ(w)))`` of
    ``shape``, made once per shape (again if its vertex or direction array or σ(W) was replaced)."""
    c = shape.__dict__.get("_py")
    if c is None or c[0] is not shape.hull_vertices or c[1] is not shape.W or c[6] is not shape.sigW:
        V, W, sW = shape.hull_vertices, shape.W, shape.sigW
        Wl, sl = [tuple(w) for w in W.tolist()], sW.tolist()
        c = (V, W, [tuple(v) for v in V.tolist()], Wl, sl, [w + (sw,) for w, sw in zip(Wl, sl)], sW)
        shape.__dict__["_py"] = c
    return c


def _dot(x, y) -> float:
    """``rowdot`` of two sequences of Python floats: products summed in index order."""
    s = x[0] * y[0]
    for i in range(1, len(x)):
        s += x[i] * y[i]
    return s


#: :func:`_dot` for d = 2 and 3, written out (the same operations: ``(x0 y0 + x1 y1) + x2 y2``)
DOTS = {2: lambda x, y: x[0] * y[0] + x[1] * y[1], 3: lambda x, y: x[0] * y[0] + x[1] * y[1] + x[2] * y[2]}


def _width(V, n) -> float:
    """:meth:`Shape.width` of one direction ``n`` (a sequence of floats) over the vertices ``V``
    (tuples of floats): the largest projection minus the smallest (the same bits when the width is
    not 0: a max and a min are exact; only their zero's sign could differ, for a flat shape)."""
    if len(n) == 2:
        n0, n1 = n
        if len(V) == 4:             # (four vertices, a box: max, min and sum written out, the same
            (a0, a1), (b0, b1), (c0, c1), (d0, d1) = V      # comparisons in the same order)
            p0, p1, p2, p3 = n0 * a0 + n1 * a1, n0 * b0 + n1 * b1, n0 * c0 + n1 * c1, n0 * d0 + n1 * d1
            hi = p0
            if p1 > hi:
                hi = p1
            if p2 > hi:
                hi = p2
            if p3 > hi:
                hi = p3
            lo = p0
            if p1 < lo:
                lo = p1
            if p2 < lo:
                lo = p2
            if p3 < lo:
                lo = p3
            t = p0 + p1 + p2 + p3
            if hi - lo > 0.0 and t - t == 0.0:
                return hi - lo
            p = np.array([p0, p1, p2, p3])      # (numpy's own max and min, as below)
            return float(p.max() - p.min())
        P = [n0 * v0 + n1 * v1 for v0, v1 in V]
    elif len(n) == 3:
        n0, n1, n2 = n
        P = [n0 * v0 + n1 * v1 + n2 * v2 for v0, v1, v2 in V]
    else:
        P = [_dot(n, v) for v in V]
    hi, lo = max(P), min(P)
    t = sum(P)
    if hi - lo > 0.0 and t - t == 0.0:              # (t finite: no NaN, which max and min may skip, no ∞)
        return hi - lo
    p = np.array(P)                 # (0, ∞ or a NaN: numpy's own max and min, their zero's sign and NaN)
    return float(p.max() - p.min())


def certify_list(shape: Shape, r0s, Cs, ages, alpha_min: float, delta: float, sides=None):
    """:func:`certify_rows` row by row on Python floats (the same bits): ``r0s``, ``Cs`` (k,) of
    sequences of d floats (one reference per row), ``ages`` (k,) ints or floats, ``sides`` None or
    ``(S, b, valid)`` (k,) lists. Returns ``(N, Q, rhs)``: lists (k,) of d-tuples and floats; row k
    is ``−N[k]·r <= −rhs[k]``."""
    _, _, V, W, _, WS, _ = _cache(shape)             # WS: (w_0, ..., w_{d-1}, σ(w)) of every candidate
    W0 = W[0]
    d = len(W0)
    dot = DOTS.get(d, _dot)
    alpha_min, delta = float(alpha_min), float(delta)
    sqrt = math.sqrt
    Ns, Qs, rhs = [], [], []
    for k in range(len(Cs)):
        r, c = r0s[k], Cs[k]
        D = [r[i] - c[i] for i in range(d)]
        nrm = sqrt(dot(D, D))
        E = tuple([x / nrm for x in D]) if nrm > 1e-12 else W0      # (D / max(nrm, 1e-12))
        if d == 2:                                  # the candidates' gaps D·w − σ(w), written out
            D0, D1 = D
            gW = [D0 * w0 + D1 * w1 - sw for w0, w1, sw in WS]
        elif d == 3:
            D0, D1, D2 = D
            gW = [D0 * w0 + D1 * w1 + D2 * w2 - sw for w0, w1, w2, sw in WS]
        else:
            gW = [dot(D, w[:d]) - w[d] for w in WS]
        gb = max(gW)                                # the first of the largest: argmax's
        sg = sum(gW)
        if sg == sg:                                # (no NaN)
            j = gW.index(gb)
        else:                                       # a NaN (or ±inf): argmax's first NaN, else its first max
            nan = [i for i, x in enumerate(gW) if x != x]
            j = nan[0] if nan else int(np.argmax(gW))
            gb = gW[j]
        wE = _width(V, E)
        n = E if dot(D, E) - wE >= gb else W[j]
        q = dot(n, c) + delta * float(ages[k])
        wn = wE if n is E else _width(V, n)           # (E's width, computed once)
        if sides is not None and sides[2][k]:
            sn = tuple([-x for x in sides[0][k]])
            qs = -float(sides[1][k])
            ws = _width(V, sn)
            if dot(sn, r) - qs - ws > dot(n, r) - q - wn:
                n, q, wn = sn, qs, ws
        Ns.append(n)
        Qs.append(q)
        rhs.append(q + wn + alpha_min + MARGIN)
    return Ns, Qs, rhs


def bounds_list(shape: Shape, rs, Ns, Qs) -> list:
    """:func:`bounds` row by row on Python floats (the same bits): ``rs``, ``Ns`` (k,) sequences of
    d floats, ``Qs`` (k,) floats -> list (k,)."""
    V = _lists(shape)[0]
    dot = DOTS.get(len(Ns[0]), _dot) if len(Ns) else _dot
    return [dot(n, r) - q - _width(V, n) for r, n, q in zip(rs, Ns, Qs)]


def choose_directions(shape: Shape, r0, C) -> np.ndarray:
    """For each centre c_k (rows of C), the unit n with the largest gap ``n·(r0 − c_k) − σ(n)``
    among the candidate directions and the Euclidean one. Returns (k, d)."""
    D = np.asarray(r0, float) - C
    nrm = rownorm(D)
    E = np.where(nrm[:, None] > 1e-12, D / np.maximum(nrm, 1e-12)[:, None], shape.W[0])
    gapW = rowdot(D[:, None, :], shape.W[None, :, :]) - shape.sigW[None, :]            # (k, |W|)
    gapE = rowdot(D, E) - shape.width(E)
    best = np.argmax(gapW, axis=1)
    useE = gapE >= gapW[np.arange(len(C)), best]
    return np.where(useE[:, None], E, shape.W[best])


def certify_rows(shape: Shape, r0, C, ages, alpha_min: float, delta: float, sides=None):
    """Rows ``G r <= g`` of (C) against the other UAVs' reference sets, directions chosen at ``r0``.

    Each other UAV k's reference lies in ``U_k = B(c_k, δ a_k) ∩ {s_k·ρ >= b_k}`` (the half-space
    only while its side commitment is valid). A row is ``n·r >= q + σ(n) + α_min + μ`` with
    ``q >= max_{ρ ∈ U_k} n·ρ``: for the disk, ``q = n·c + δ a`` (n the best candidate direction);
    for the side commitment, ``n = −s``, ``q = −b``; the one with the larger slack at r0 is used.

    Parameters
    ----------
    r0 : ndarray (d,) or (k, d)   the reference(s) the directions are chosen at
    C : ndarray (k, d)  centres
    ages : (k,)         effective ages (steps the reference may have moved in)
    sides : (S (k, d), b (k,), valid (k,) bool), optional

    Returns
    -------
    G (k, d), g (k,), N (k, d), Q (k,)   — row k is ``−N[k]·r <= −(Q[k] + σ + α + μ)``
    """
    d = np.shape(r0)[-1]
    if not len(C):
        return np.zeros((0, d)), np.zeros(0), np.zeros((0, d)), np.zeros(0)
    if len(C) <= SMALL and np.ndim(delta) == 0 and np.ndim(alpha_min) == 0 and _rowwise(r0, C, ages) and \
            (sides is None or [np.shape(x) for x in sides] == [np.shape(C), (len(C),), (len(C),)]):
        k = len(C)                                   # row by row, Python floats
        r0 = np.asarray(r0, float)
        rl = r0.tolist()
        rs = rl if r0.ndim == 2 else [rl] * k
        sl = None
        if sides is not None:
            S, b, valid = sides
            sl = (np.asarray(S, float).reshape(k, d).tolist(), np.asarray(b, float).reshape(k).tolist(),
                  np.asarray(valid, bool).reshape(k).tolist())
        N, Q, rhs = certify_list(shape, rs, np.asarray(C, float).tolist(), np.asarray(ages, float).reshape(k).tolist(),
                                 alpha_min, delta, sl)
        Na = np.array(N, float).reshape(k, d)
        return -Na, -np.array(rhs, float), Na, np.array(Q, float)
    N = choose_directions(shape, r0, C)
    Q = rowdot(N, C) + delta * np.asarray(ages, float)
    if sides is not None:
        S, b, valid = sides
        if np.any(valid):
            Ns, Qs = -np.asarray(S, float), -np.asarray(b, float)
            gap_d = rowdot(N, r0) - Q - shape.width(N)
            gap_s = rowdot(Ns, r0) - Qs - shape.width(Ns)
            use = valid & (gap_s > gap_d)
            N = np.where(use[:, None], Ns, N)
            Q = np.where(use, Qs, Q)
    rhs = Q + shape.width(N) + alpha_min + MARGIN
    return -N, -rhs, N, Q


def _rowwise(r, C, v, scalar=False) -> bool:
    """The shapes the small paths take (others go to the numpy code, which broadcasts): ``r`` (d,) or
    (k, d) with C (k, d), and ``v`` (k,) (or a scalar when ``scalar``)."""
    k, rs, vs = len(C), np.shape(r), np.shape(v)
    return (len(rs) == 1 or rs[0] == k) and (vs == (k,) or (scalar and vs == ()))


def bounds(shape: Shape, r, N, Q) -> np.ndarray:
    """The certified lower bound on the next-step distance to each row's UAV: (k,)
    ``n·r − q − σ(n)`` (valid whether or not it reaches α_min)."""
    if 0 < len(N) <= SMALL and np.ndim(N) == 2 and _rowwise(r, N, Q, scalar=True):   # row by row, Python floats
        N, r = np.asarray(N, float), np.asarray(r, float)
        rl = r.tolist()
        return np.array(bounds_list(shape, rl if r.ndim == 2 else [rl] * len(N), N.tolist(),
                                    np.broadcast_to(np.asarray(Q, float), (len(N),)).tolist()), float)
    return rowdot(N, r) - Q - shape.width(N)


def motion_rows(r_prev, delta: float):
    """``|r − r_prev|_∞ <= δ/√d`` as rows ``G r <= g``: implies ``‖r − r_prev‖ <= δ`` (M)."""
    E, g = motion_bounds(r_prev, delta)
    return E, np.array(g)


def motion_bounds(r_prev, delta: float):
    """:func:`motion_rows` with the right-hand side as a list of Python floats: (E (2d, d), g list)."""
    d = len(r_prev)
    s = _STEP.get((delta, d))
    if s is None:
        s = _STEP[(delta, d)] = float(delta / np.sqrt(d))
    E = _AXES.get(d)
    if E is None:
        E = _AXES[d] = np.vstack([np.eye(d), -np.eye(d)])
        E.flags.writeable = False
    # (r_prev + s, −(r_prev − s)), element by element in Python floats: the same IEEE operations
    rl = r_prev.tolist() if isinstance(r_prev, np.ndarray) and r_prev.dtype == np.float64 else \
        [float(v) for v in r_prev]
    return E, [v + s for v in rl] + [-(v - s) for v in rl]


_AXES: dict = {}
_STEP: dict = {}
