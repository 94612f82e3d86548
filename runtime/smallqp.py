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


class DenseQP:
    """A persistent OSQP workspace for ``n``-variable QPs with up to ``rows`` constraints (padded
    with inactive rows), updated in place; answers re-checked exactly like :func:`solve_qp`.

    Owned by one agent: OSQP keeps state between solves (warm start, adapted rho), so sharing one
    between agents would make results depend on the order agents are stepped in.
    """

    def __init__(self, n: int, rows: int = 64):
        self.n, self.rows, self.s = n, rows, None

    def _setup(self, Q, q, G, g):
        import osqp
        import scipy.sparse as sp
        n, k = self.n, self.rows
        self._iu = np.triu_indices(n)
        P = sp.csc_matrix((np.ones(len(self._iu[0])), (self._iu[0], self._iu[1])), shape=(n, n))
        A = sp.csc_matrix(np.ones((k, n)))
        self.s = osqp.OSQP(algebra="builtin")
        self.s.setup(P=P, q=np.zeros(n), A=A, l=np.full(k, -np.inf), u=np.full(k, 1e20), verbose=False,
                     eps_abs=1e-10, eps_rel=1e-10, polishing=False, max_iter=20000, warm_starting=True)
        # the order in which CSC stores the entries (column-major) of the two patterns
        self._pord = np.lexsort((self._iu[0], self._iu[1]))

    def solve(self, Q, q, G, g):
        G = np.asarray(G, float)
        g = np.asarray(g, float)
        if not np.all(np.isfinite(g)):
            return None
        if len(g) > self.rows:
            self.rows, self.s = 2 * len(g), None
        if self.s is None:
            self._setup(Q, q, G, g)
        k = self.rows
        Gp = np.zeros((k, self.n))
        Gp[: len(g)] = G
        up = np.full(k, 1e20)
        up[: len(g)] = g - TIGHTEN
        Px = Q[self._iu][self._pord]
        self.s.update(q=np.asarray(q, float), u=up, l=np.full(k, -np.inf), Px=Px, Ax=Gp.ravel(order="F"))
        res = self.s.solve(raise_error=False)
        z = res.x
        if z is None or len(z) != self.n or not np.all(np.isfinite(z)):
            return None
        if not np.all(G @ z <= g):
            return None
        return np.array(z)
