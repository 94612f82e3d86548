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


def _pairs(G, g):
    m = len(g)
    I, J = np.triu_indices(m, 1)
    det = G[I, 0] * G[J, 1] - G[I, 1] * G[J, 0]
    ok = np.abs(det) > 1e-12
    I, J, det = I[ok], J[ok], det[ok]
    x = (g[I] * G[J, 1] - G[I, 1] * g[J]) / det
    y = (G[I, 0] * g[J] - g[I] * G[J, 0]) / det
    return np.column_stack([x, y])


def _feasible(C, G, g, tol):
    scale = tol * np.maximum(1.0, np.abs(g))
    return np.all(C @ G.T <= g + scale, axis=1)


def qp2(Q, q, G, g, tol: float = FEAS_TOL):
    """Solve ``min ½uᵀQu + qᵀu  s.t.  G u <= g`` for u ∈ R², Q ≻ 0.

    Returns
    -------
    u : ndarray, shape (2,) or None when infeasible
    """
    Q = np.asarray(Q, float)
    Qi = np.linalg.inv(Q)
    u0 = -Qi @ q
    GQ = G @ Qi
    den = np.sum(GQ * G, axis=1)
    lam = (G @ u0 - g) / np.where(den > 1e-15, den, np.inf)
    C = np.vstack([u0[None, :], u0[None, :] - lam[:, None] * GQ, _pairs(G, g)])
    ok = _feasible(C, G, g, tol)
    if not np.any(ok):
        return None
    C = C[ok]
    cost = 0.5 * np.einsum("ij,jk,ik->i", C, Q, C) + C @ q
    return C[np.argmin(cost)]


def lp2(c, G, g, tol: float = FEAS_TOL):
    """Solve ``min c·u  s.t.  G u <= g`` for u ∈ R² over a bounded feasible set (vertex enumeration)."""
    C = _pairs(G, g)
    ok = _feasible(C, G, g, tol) if len(C) else np.zeros(0, bool)
    if not np.any(ok):
        return None
    C = C[ok]
    return C[np.argmin(C @ c)]
