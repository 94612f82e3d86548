"""Separation rows: pure functions from references and disks to linear constraints (docs/method.md §7).

Every UAV ``i`` keeps its positions in ``r_i + P Ξ_0`` (its tube; ``P Ξ_0`` is the position
projection of the grid's RPI set, the same for every UAV). A unit vector ``n`` separates two tubes
with a gap of at least ``n·(r_i − r_j) − σ(n)``, where ``σ(n) = h(n) + h(−n)`` is the width of
``P Ξ_0`` along ``n`` (``h`` its support function). The other UAV's reference is only known to lie
in the disk ``B(c_j, δ a_j)``; so the row

    n·(r_i − c_j) >= σ(n) + α_min + δ a_j + μ                                   (C)

certifies ``‖p_i − p_j‖ >= n·(p_i − p_j) >= α_min`` at the next step whatever ``j`` does (μ is the
numerical margin of :data:`MARGIN`).
"""
from __future__ import annotations

import itertools

import numpy as np

#: numerical margin (m) added to every certified row: larger than the QP solvers' feasibility
#: tolerance, so that an accepted solution meets the exact row with room to spare.
MARGIN = 1e-6


def candidate_directions(d: int) -> np.ndarray:
    """Unit vectors tried as separating directions: the axes, face and space diagonals, (k, d)."""
    W = np.array([w for w in itertools.product((-1, 0, 1), repeat=d) if any(w)], float)
    return W / np.linalg.norm(W, axis=1)[:, None]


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
        self.W = candidate_directions(self.d)
        self.sigW = self.width(self.W)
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

    def support(self, N) -> np.ndarray:
        """h(n) for each row n of N (k, d) -> (k,)."""
        return np.max(np.atleast_2d(N) @ self.V.T, axis=1)

    def width(self, N) -> np.ndarray:
        """σ(n) = h(n) + h(−n) for each row of N -> (k,)."""
        P = np.atleast_2d(N) @ self.V.T
        return P.max(axis=1) - P.min(axis=1)


def choose_directions(shape: Shape, r0, C) -> np.ndarray:
    """For each centre c_k (rows of C), the unit n with the largest gap ``n·(r0 − c_k) − σ(n)``
    among the candidate directions and the Euclidean one. Returns (k, d)."""
    D = r0[None, :] - C
    nrm = np.linalg.norm(D, axis=1)
    E = np.where(nrm[:, None] > 1e-12, D / np.maximum(nrm, 1e-12)[:, None], shape.W[0])
    gapW = D @ shape.W.T - shape.sigW[None, :]            # (k, |W|)
    gapE = np.sum(D * E, axis=1) - shape.width(E)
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
    C : ndarray (k, d)  centres
    ages : (k,)         effective ages (steps the reference may have moved in)
    sides : (S (k, d), b (k,), valid (k,) bool), optional

    Returns
    -------
    G (k, d), g (k,), N (k, d), Q (k,)   — row k is ``−N[k]·r <= −(Q[k] + σ + α + μ)``
    """
    d = len(r0)
    if not len(C):
        return np.zeros((0, d)), np.zeros(0), np.zeros((0, d)), np.zeros(0)
    N = choose_directions(shape, r0, C)
    Q = np.sum(N * C, axis=1) + delta * np.asarray(ages, float)
    if sides is not None:
        S, b, valid = sides
        if np.any(valid):
            Ns, Qs = -np.asarray(S, float), -np.asarray(b, float)
            gap_d = np.sum(N * r0, axis=1) - Q - shape.width(N)
            gap_s = np.sum(Ns * r0, axis=1) - Qs - shape.width(Ns)
            use = valid & (gap_s > gap_d)
            N = np.where(use[:, None], Ns, N)
            Q = np.where(use, Qs, Q)
    rhs = Q + shape.width(N) + alpha_min + MARGIN
    return -N, -rhs, N, Q


def bounds(shape: Shape, r, N, Q) -> np.ndarray:
    """The certified lower bound on the next-step distance to each row's UAV: (k,)
    ``n·r − q − σ(n)`` (valid whether or not it reaches α_min)."""
    return np.sum(N * r[None, :], axis=1) - Q - shape.width(N)


def motion_rows(r_prev, delta: float):
    """``|r − r_prev|_∞ <= δ/√d`` as rows ``G r <= g``: implies ``‖r − r_prev‖ <= δ`` (M)."""
    d = len(r_prev)
    s = delta / np.sqrt(d)
    E = np.vstack([np.eye(d), -np.eye(d)])
    return E, np.concatenate([r_prev + s, -(r_prev - s)])
