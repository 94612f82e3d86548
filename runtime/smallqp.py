"""Small dense QPs ``min ½zᵀQz + qᵀz s.t. G z <= g`` by OSQP, with an exact check of the answer.

The solver runs on rows tightened by :data:`TIGHTEN`; its answer is accepted only if it meets every
*untightened* row exactly (no tolerance), so a solver inaccuracy can never turn into a violated
constraint: it turns into ``None``, which callers treat as "no certified move" (docs/method.md §7).
"""
from __future__ import annotations

import numpy as np

TIGHTEN = 1e-7


def solve_qp(Q, q, G, g, warm=None):
    """Return z (n,) meeting ``G z <= g`` exactly, or None.

    Parameters
    ----------
    Q : ndarray (n, n) positive definite
    q : ndarray (n,)
    G : ndarray (k, n)
    g : ndarray (k,)
    """
    import osqp
    import scipy.sparse as sp
    G = np.asarray(G, float)
    g = np.asarray(g, float)
    if not np.all(np.isfinite(g)):
        return None
    n = len(q)
    s = osqp.OSQP()
    s.setup(P=sp.csc_matrix(np.triu(Q)), q=np.asarray(q, float), A=sp.csc_matrix(G),
            l=np.full(len(g), -np.inf), u=g - TIGHTEN, verbose=False, eps_abs=1e-10, eps_rel=1e-10,
            polishing=False, max_iter=20000)
    if warm is not None:
        s.warm_start(x=warm)
    res = s.solve(raise_error=False)
    z = res.x
    if z is None or len(z) != n or not np.all(np.isfinite(z)):
        return None
    if not np.all(G @ z <= g):
        return None
    return z
