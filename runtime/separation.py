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


def bounds(shape: Shape, r, N, Q) -> np.ndarray:
    """The certified lower bound on the next-step distance to each row's UAV: (k,)
    ``n·r − q − σ(n)`` (valid whether or not it reaches α_min)."""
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
