"""Exact solvers for the runtime's two-variable problems (no modelling layer, no set-up per step).

Both online problems of setsynth have two decision variables (the input of the one-step DRHC-LF
problem (30)-(32); the equilibrium position of the grid command governor). For a strictly convex
QP ``min ½uᵀQu + qᵀu s.t. G u <= g`` in two variables the optimum is the unconstrained minimiser,
the minimiser on one constraint line, or the intersection of two constraint lines; all candidates
are formed at once (vectorised) and the cheapest feasible one is returned. Exact up to rounding,
with no iteration count, no warm start to manage and no failure mode but "infeasible".
"""
from __future__ import annotations

import numpy as np

FEAS_TOL = 1e-9


_TRIU: dict = {}


def _pairs(G, g):
    m = len(g)
    if m not in _TRIU:
        _TRIU[m] = np.triu_indices(m, 1)
    I, J = _TRIU[m]
    det = G[I, 0] * G[J, 1] - G[I, 1] * G[J, 0]
    ok = np.abs(det) > 1e-12
    I, J, det = I[ok], J[ok], det[ok]
    x = (g[I] * G[J, 1] - G[I, 1] * g[J]) / det
    y = (G[I, 0] * g[J] - g[I] * G[J, 0]) / det
    return np.column_stack([x, y])


def _feasible(C, G, g, tol):
    return np.all(C @ G.T <= g + tol * np.maximum(1.0, np.abs(g)), axis=1)


SMALL = 24      # up to this many rows, plain Python floats beat numpy's per-call overhead


def _qp2_small(Q, q, G, g, tol):
    """The same enumeration as :func:`qp2` in plain floats (for the few rows left after pruning)."""
    a, b, c = float(Q[0][0]), 0.5 * (float(Q[0][1]) + float(Q[1][0])), float(Q[1][1])
    det = a * c - b * b
    ia, ib, ic = c / det, -b / det, a / det                # Q⁻¹
    q0, q1 = float(q[0]), float(q[1])
    u0, u1 = -(ia * q0 + ib * q1), -(ib * q0 + ic * q1)
    sl = [tol * max(1.0, abs(gi)) for gi in g]
    rows = list(zip(G, g, sl))

    def feasible(x, y):
        for (r0, r1), gi, si in rows:
            if r0 * x + r1 * y > gi + si:
                return False
        return True

    def cost(x, y):
        return 0.5 * (a * x * x + 2 * b * x * y + c * y * y) + q0 * x + q1 * y

    if feasible(u0, u1):
        return (u0, u1)
    best, bc = None, float("inf")
    for (r0, r1), gi, si in rows:                          # one active row (KKT with λ > 0)
        w0, w1 = ia * r0 + ib * r1, ib * r0 + ic * r1
        den = r0 * w0 + r1 * w1
        lam = (r0 * u0 + r1 * u1 - gi) / den if den > 1e-15 else 0.0
        if lam > 0:
            x, y = u0 - lam * w0, u1 - lam * w1
            if feasible(x, y):
                cc = cost(x, y)
                if cc < bc:
                    best, bc = (x, y), cc
    if best is not None:
        return best
    m = len(rows)
    for i in range(m):                                     # two active rows
        (a0, a1), gi, _ = rows[i]
        for k in range(i + 1, m):
            (b0, b1), gk, _ = rows[k]
            dd = a0 * b1 - a1 * b0
            if abs(dd) <= 1e-12:
                continue
            x, y = (gi * b1 - a1 * gk) / dd, (a0 * gk - gi * b0) / dd
            if feasible(x, y):
                cc = cost(x, y)
                if cc < bc:
                    best, bc = (x, y), cc
    return best


def prune(G, g, box):
    """Rows of ``G u <= g`` that can bind inside the box ``|u| <= box``, and the box rows.

    A row with ``|G_i|·box <= g_i`` holds on the whole box, so it cannot change the solution; most
    facets of a one-step target set are of that kind, and dropping them shrinks the enumeration
    from O(m²) pairs to a few dozen.
    """
    keep = np.abs(G) @ box > g
    e = np.eye(len(box))
    return np.vstack([G[keep], e, -e]), np.concatenate([g[keep], box, box])


def qp2(Q, q, G, g, tol: float = FEAS_TOL, box=None):
    """Solve ``min ½uᵀQu + qᵀu  s.t.  G u <= g`` (and ``|u| <= box`` if given) for u ∈ R², Q ≻ 0.

    Returns
    -------
    u : ndarray, shape (2,) or None when infeasible
    """
    if box is not None:
        G, g = prune(G, g, box)
    if len(g) <= SMALL:
        u = _qp2_small(Q, q, G.tolist(), g.tolist(), tol)
        return None if u is None else np.array(u)
    Q = np.asarray(Q, float)
    Qi = np.linalg.inv(Q)
    u0 = -Qi @ q
    r0 = G @ u0 - g
    slack = tol * np.maximum(1.0, np.abs(g))
    if np.all(r0 <= slack):
        return u0                                   # the unconstrained minimiser is feasible
    # one active row i: u = u0 − λ_i Q⁻¹ G_iᵀ; optimal (KKT) as soon as it is feasible with λ_i > 0
    GQ = G @ Qi
    den = np.sum(GQ * G, axis=1)
    lam = r0 / np.where(den > 1e-15, den, np.inf)
    C1 = u0[None, :] - lam[:, None] * GQ
    ok = (lam > 0) & np.all(C1 @ G.T <= (g + slack)[None, :], axis=1)
    if np.any(ok):
        C1 = C1[ok]
        return C1[np.argmin(0.5 * np.einsum("ij,jk,ik->i", C1, Q, C1) + C1 @ q)]
    # two active rows: the cheapest feasible vertex
    C = _pairs(G, g)
    ok = _feasible(C, G, g, tol) if len(C) else np.zeros(0, bool)
    if not np.any(ok):
        return None
    C = C[ok]
    cost = 0.5 * np.einsum("ij,jk,ik->i", C, Q, C) + C @ q
    return C[np.argmin(cost)]


def lp2(c, G, g, tol: float = FEAS_TOL, box=None):
    """Solve ``min c·u  s.t.  G u <= g`` for u ∈ R² over a bounded feasible set (vertex enumeration)."""
    if box is not None:
        G, g = prune(G, g, box)
    C = _pairs(G, g)
    ok = _feasible(C, G, g, tol) if len(C) else np.zeros(0, bool)
    if not np.any(ok):
        return None
    C = C[ok]
    return C[np.argmin(C @ c)]
