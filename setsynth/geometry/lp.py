"""Small linear programs on polytopes: support functions, Chebyshev centre, boundedness.

The solver is HiGHS through ``highspy``; a model is built once per polytope
and re-solved with a new cost for every direction (warm start), which is an
order of magnitude faster than a fresh ``scipy.optimize.linprog`` call per
direction. ``scipy.optimize.linprog`` is the fallback when HiGHS does not
report an optimum.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linprog
from scipy.sparse import csc_matrix

from ..errors import EmptySetError, GeometryError, UnboundedSetError
from ..sets import Polytope

try:  # pragma: no cover - import guard
    import highspy
    _INF = highspy.kHighsInf
except ImportError:  # pragma: no cover
    highspy = None
    _INF = np.inf


def _new_highs():
    """A silent ``highspy.Highs``: its constructor prints a banner on the C-level stdout once per
    process, which would end up among a command's results, so that first construction runs with
    file descriptor 1 pointed at /dev/null."""
    global _BANNER_DONE
    if not _BANNER_DONE:
        import os
        import sys
        sys.stdout.flush()
        saved = os.dup(1)
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(null, 1)
            h = highspy.Highs()
        finally:
            os.dup2(saved, 1)
            os.close(saved)
            os.close(null)
        _BANNER_DONE = True
    else:
        h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    return h


_BANNER_DONE = False


class _HighsLP:
    """``max c·x  s.t.  A x <= b`` for a fixed (A, b) and many costs ``c``."""

    def __init__(self, A: np.ndarray, b: np.ndarray, lower=None, upper=None):
        self.A, self.b = A, b
        m, n = A.shape
        self.n = n
        self.lower = np.full(n, -np.inf) if lower is None else np.asarray(lower, float)
        self.upper = np.full(n, np.inf) if upper is None else np.asarray(upper, float)
        self.h = None
        if highspy is None:
            return
        h = _new_highs()
        lp = highspy.HighsLp()
        lp.num_col_, lp.num_row_ = n, m
        lp.col_cost_ = np.zeros(n)
        lp.col_lower_ = np.where(np.isfinite(self.lower), self.lower, -_INF)
        lp.col_upper_ = np.where(np.isfinite(self.upper), self.upper, _INF)
        lp.row_lower_ = np.full(m, -_INF)
        lp.row_upper_ = np.asarray(b, float)
        M = csc_matrix(A)
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_ = M.indptr
        lp.a_matrix_.index_ = M.indices
        lp.a_matrix_.value_ = M.data
        lp.sense_ = highspy.ObjSense.kMaximize
        h.passModel(lp)
        self.h = h
        self._idx = np.arange(n, dtype=np.int32)

    def maximize(self, c: np.ndarray):
        """Return (status, value, x) with status in {'optimal', 'infeasible', 'unbounded'}."""
        if self.h is not None:
            self.h.changeColsCost(self.n, self._idx, np.asarray(c, float))
            self.h.run()
            st = self.h.getModelStatus()
            if st == highspy.HighsModelStatus.kOptimal:
                x = np.array(self.h.getSolution().col_value)
                return "optimal", float(c @ x), x
            if st == highspy.HighsModelStatus.kInfeasible:
                return "infeasible", -np.inf, None
            if st == highspy.HighsModelStatus.kUnbounded:
                return "unbounded", np.inf, None
        # fallback: scipy (also settles HiGHS's kUnboundedOrInfeasible)
        res = linprog(-np.asarray(c, float), A_ub=self.A, b_ub=self.b,
                      bounds=list(zip(np.where(np.isfinite(self.lower), self.lower, None),
                                      np.where(np.isfinite(self.upper), self.upper, None))),
                      method="highs")
        if res.status == 0:
            return "optimal", float(-res.fun), res.x
        if res.status == 2:
            return "infeasible", -np.inf, None
        if res.status == 3:
            return "unbounded", np.inf, None
        raise GeometryError(f"LP solver failed: {res.message}")


def support(P: Polytope, directions) -> np.ndarray:
    """Support function ``h_P(a) = max_{x∈P} a·x`` for each row ``a`` of ``directions``.

    Parameters
    ----------
    P : Polytope
    directions : array_like, shape (k, n) or (n,)

    Returns
    -------
    ndarray, shape (k,) or scalar
        ``+inf`` where P is unbounded in that direction.

    Raises
    ------
    EmptySetError
        P is empty.
    """
    d = np.atleast_2d(np.asarray(directions, dtype=float))
    if d.shape[1] != P.dim:
        raise GeometryError(f"directions must have {P.dim} columns, got shape {d.shape}")
    lp = _HighsLP(P.A, P.b)
    out = np.empty(d.shape[0])
    for k, a in enumerate(d):
        st, val, _ = lp.maximize(a)
        if st == "infeasible":
            raise EmptySetError("support function of an empty polytope")
        out[k] = val
    return out if np.ndim(directions) == 2 else out[0]


def chebyshev_center(P: Polytope) -> tuple[np.ndarray, float]:
    """Centre and radius of the largest Euclidean ball in P.

    Returns
    -------
    center : ndarray, shape (n,)
    radius : float
        Negative when P is empty (the LP then measures the worst violation).

    Raises
    ------
    UnboundedSetError
        The inscribed radius is unbounded (P contains arbitrarily large balls).
    """
    n = P.dim
    A = np.hstack([P.A, np.ones((P.n_facets, 1))])
    lp = _HighsLP(A, P.b, lower=np.r_[np.full(n, -np.inf), -1.0])
    c = np.zeros(n + 1)
    c[-1] = 1.0
    st, val, x = lp.maximize(c)
    if st == "unbounded":
        raise UnboundedSetError("Chebyshev radius is unbounded")
    if st != "optimal":
        return np.full(n, np.nan), -1.0
    return x[:n], float(x[n])


def is_empty(P: Polytope, tol=None) -> bool:
    """True when P has no point (within tolerance)."""
    from ..tolerance import get_tolerance
    tol = get_tolerance(tol)
    if P.trivially_empty:
        return True
    try:
        _, r = chebyshev_center(P)
    except UnboundedSetError:
        return False
    return r < -tol.atol


def is_full_dimensional(P: Polytope, tol=None) -> bool:
    """True when P contains a ball of radius larger than ``tol.ztol``·scale."""
    from ..tolerance import get_tolerance
    tol = get_tolerance(tol)
    try:
        _, r = chebyshev_center(P)
    except UnboundedSetError:
        return True
    return r > max(tol.atol, tol.ztol)


def is_bounded(P: Polytope, tol=None) -> bool:
    """True when ``{y : A y <= 0} = {0}``: the rows of A positively span R^n.

    Checked by one LP, ``Aᵀλ = 0, λ >= 1`` feasible, together with ``rank A = n``.
    An empty polytope counts as bounded.
    """
    A = P.A
    if A.shape[0] <= A.shape[1] or np.linalg.matrix_rank(A) < A.shape[1]:
        return False
    res = linprog(np.zeros(A.shape[0]), A_eq=A.T, b_eq=np.zeros(A.shape[1]),
                  bounds=[(1.0, None)] * A.shape[0], method="highs")
    return res.status == 0
