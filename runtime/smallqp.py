"""Small dense QPs ``min ½zᵀQz + qᵀz s.t. G z <= g`` by DAQP (OSQP as fallback), with an exact check.

The solver runs on rows tightened by :data:`TIGHTEN`; its answer is accepted only if it meets every
*untightened* row exactly (no tolerance), so a solver inaccuracy can never turn into a violated
constraint: it turns into ``None``, which callers treat as "no certified move" (docs/method.md §7).

Solvers (docs/method.md §7.2, step 4). The runtime's QPs are small and dense (a handful of variables,
tens of rows), the case a dual active-set method is made for: DAQP (Arnström, Bemporad, Axehill,
IEEE TAC 2022) is the primary solver. Its answer takes one of three paths, counted in
:data:`COUNTS` (process-wide; :func:`qp_counts`):

* ``daqp`` — DAQP reports an optimum and it passes the exact check: accepted;
* ``daqp_infeasible`` — DAQP reports the (tightened) problem infeasible: ``None``, no move;
* ``fallback`` — anything else (iteration limit, cycling, a singular factorisation, or an
  "optimum" that fails the exact check): the same problem goes to OSQP, whose answer is checked
  exactly like DAQP's; ``fallback_none`` counts the fallbacks that gave no checked answer either.

:func:`use_solver` makes OSQP the primary solver (paths ``osqp``, ``osqp_none``) — for the benchmark
that compares the two in one run, and for tests.
"""
from __future__ import annotations

import contextlib
import math
import threading
from collections import Counter

import numpy as np

from .qp import le_all

TIGHTEN = 1e-7

#: DAQP settings: a primal tolerance well inside :data:`TIGHTEN` (an answer within it of the tightened
#: rows meets the untightened ones), the default iteration limit made explicit
DAQP_SETTINGS = {"primal_tol": 1e-9, "iter_limit": 1000}

#: solves by path (see the module docstring); reset with :func:`reset_counts`
COUNTS: Counter = Counter()

_PRIMARY = ["daqp"]
SOLVERS = ("daqp", "osqp")
_INF = 1e30                 # DAQP's infinity


def qp_counts() -> dict:
    """Solves so far in this process, by path: ``{path: count}``."""
    return dict(COUNTS)


def reset_counts() -> None:
    """Zero :data:`COUNTS`."""
    COUNTS.clear()


_RUNS = threading.local()       # the calling thread's open :func:`counting` blocks


def _count(path: str) -> None:
    """One solve by ``path``: in :data:`COUNTS` and in every :func:`counting` block open in this thread."""
    COUNTS[path] += 1
    for c in getattr(_RUNS, "open", ()):
        c[path] += 1


@contextlib.contextmanager
def counting():
    """The solves of the calling thread inside a ``with`` block, by path: yields a Counter that the
    solves fill as they happen (per thread: a run in another thread at the same time is not in it;
    blocks may nest, each counts). ``simulate`` records its run's ``qp_paths`` this way."""
    c: Counter = Counter()
    if not hasattr(_RUNS, "open"):
        _RUNS.open = []
    _RUNS.open.append(c)
    try:
        yield c
    finally:                    # by identity (two Counters with the same counts compare equal)
        del _RUNS.open[next(i for i, o in enumerate(_RUNS.open) if o is c)]


def primary_solver() -> str:
    """The primary solver of the runtime's dense QPs: ``"daqp"`` (default) or ``"osqp"``."""
    return _PRIMARY[0]


@contextlib.contextmanager
def use_solver(name: str):
    """Make ``name`` (``"daqp"`` or ``"osqp"``) the primary solver inside a ``with`` block."""
    if name not in SOLVERS:
        raise ValueError(f"unknown QP solver {name!r} ({', '.join(SOLVERS)})")
    old = _PRIMARY[0]
    _PRIMARY[0] = name
    try:
        yield name
    finally:
        _PRIMARY[0] = old


_SENSE: dict = {}
_LOW: dict = {}
_CLIPPED: dict = {}            # id -> (a read-only lower-bound array, its clipped copy)
_DAQP: list = [None]          # daqp.solve, imported on first use


def _daqp():
    import daqp
    _DAQP[0] = daqp.solve
    return daqp.solve


def daqp_solve(H, f, A, bu, bl=None):
    """One DAQP solve of ``min ½zᵀHz + fᵀz s.t. bl <= A z <= bu`` (``bl`` default −∞).

    Parameters
    ----------
    H : ndarray, shape (n, n)
        Positive definite.
    f : ndarray, shape (n,)
    A : ndarray, shape (k, n)
    bu, bl : ndarray, shape (k,)

    Returns
    -------
    z : ndarray, shape (n,) or None
        The answer when DAQP reports an optimum (unchecked: the caller checks it exactly).
    status : str
        ``"optimal"``, ``"infeasible"`` or ``"failed"`` (any other exit flag, or a non-finite answer).
    """
    solve = _DAQP[0] or _daqp()
    k = len(bu)
    if k not in _SENSE:
        _SENSE[k] = np.zeros(k, dtype=np.intc)
        _LOW[k] = np.full(k, -_INF)
    if bl is None:
        bl = _LOW[k]
    else:
        hit = _CLIPPED.get(id(bl))
        if hit is not None and hit[0] is bl:
            bl = hit[1]
        else:
            src = bl
            bl = np.maximum(np.asarray(bl, float), -_INF)
            # a read-only array owning its data cannot change: its clipped copy is kept (with it,
            # so that its id is not reused), e.g. the DMPC's constant lower bounds
            if isinstance(src, np.ndarray) and not src.flags.writeable and src.base is None:
                if len(_CLIPPED) > 256:
                    _CLIPPED.clear()
                _CLIPPED[id(src)] = (src, bl)
    z, _, flag, _ = solve(np.ascontiguousarray(H, dtype=float), np.ascontiguousarray(f, dtype=float),
                          np.ascontiguousarray(A, dtype=float), np.ascontiguousarray(bu, dtype=float),
                          np.ascontiguousarray(bl, dtype=float), _SENSE[k], **DAQP_SETTINGS)
    if flag == 1:
        z = np.asarray(z, float)
        return (z, "optimal") if all(map(math.isfinite, z.tolist())) else (None, "failed")
    if flag == -1:
        return None, "infeasible"
    return None, "failed"


def _checked(z, G, g, n):
    """z if it is a finite (n,) vector meeting every row ``G z <= g`` exactly, else None."""
    if z is None or len(z) != n or not all(map(math.isfinite, np.asarray(z, float).ravel().tolist())):
        return None
    if not le_all(G.dot(z), g):
        return None
    return np.array(z)


def _osqp_once(Q, q, G, g, warm=None):
    import osqp
    import scipy.sparse as sp
    s = osqp.OSQP()
    s.setup(P=sp.csc_matrix(np.triu(Q)), q=np.asarray(q, float), A=sp.csc_matrix(G),
            l=np.full(len(g), -np.inf), u=g - TIGHTEN, verbose=False, eps_abs=1e-10, eps_rel=1e-10,
            polishing=False, max_iter=20000)
    if warm is not None:
        s.warm_start(x=warm)
    return s.solve(raise_error=False).x


def solve_paths(daqp_once, osqp_once, check):
    """The paths of the module docstring, counted in :data:`COUNTS`, for any QP.

    Parameters
    ----------
    daqp_once : callable () -> (z or None, status)   DAQP's raw answer (:func:`daqp_solve`)
    osqp_once : callable () -> z or None              OSQP's raw answer
    check : callable z -> accepted answer or None      the exact check (no tolerance)

    Returns
    -------
    What ``check`` returned for the answer taken, or None (no checked answer).
    """
    if _PRIMARY[0] == "daqp":
        z, status = daqp_once()
        if status == "optimal":
            out = check(z)
            if out is not None:
                _count("daqp")
                return out
        elif status == "infeasible":
            _count("daqp_infeasible")
            return None
        _count("fallback")
        out = check(osqp_once())
        if out is None:
            _count("fallback_none")
        return out
    out = check(osqp_once())
    _count("osqp" if out is not None else "osqp_none")
    return out


def _solve(Q, q, G, g, osqp_solve):
    """:func:`solve_paths` of ``min ½zᵀQz + qᵀz s.t. G z <= g`` (rows tightened for the solvers)."""
    n = len(q)
    return solve_paths(lambda: daqp_solve(Q, q, G, g - TIGHTEN), osqp_solve, lambda z: _checked(z, G, g, n))


def solve_qp(Q, q, G, g, warm=None):
    """Return z (n,) meeting ``G z <= g`` exactly, or None.

    Parameters
    ----------
    Q : ndarray (n, n) positive definite
    q : ndarray (n,)
    G : ndarray (k, n)
    g : ndarray (k,)
    warm : ndarray (n,), optional
        A warm start for the OSQP path.
    """
    G = np.asarray(G, float)
    g = np.asarray(g, float)
    if not np.all(np.isfinite(g)):
        return None
    return _solve(Q, q, G, g, lambda: _osqp_once(Q, q, G, g, warm))


class DenseQP:
    """A solver for ``n``-variable QPs with up to ``rows`` constraints, answers re-checked exactly
    like :func:`solve_qp`; DAQP (stateless) first, then this object's persistent OSQP workspace
    (padded with inactive rows, updated in place) on the fallback path or when OSQP is the primary.

    Owned by one agent: OSQP keeps state between solves (warm start, adapted rho), so sharing one
    between agents would make results depend on the order agents are stepped in.
    """

    def __init__(self, n: int, rows: int = 64):
        self.n, self.rows, self.s = n, rows, None

    def _setup(self):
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

    def _osqp(self, Q, q, G, g):
        if len(g) > self.rows:
            self.rows, self.s = 2 * len(g), None
        if self.s is None:
            self._setup()
        k = self.rows
        Gp = np.zeros((k, self.n))
        Gp[: len(g)] = G
        up = np.full(k, 1e20)
        up[: len(g)] = g - TIGHTEN
        Px = Q[self._iu][self._pord]
        self.s.update(q=np.asarray(q, float), u=up, l=np.full(k, -np.inf), Px=Px, Ax=Gp.ravel(order="F"))
        return self.s.solve(raise_error=False).x

    def solve(self, Q, q, G, g):
        """Return z (n,) meeting ``G z <= g`` exactly, or None (shapes as :func:`solve_qp`)."""
        G = np.asarray(G, float)
        g = np.asarray(g, float)
        if not all(map(math.isfinite, g.ravel().tolist())):
            return None
        return _solve(Q, q, G, g, lambda: self._osqp(Q, q, G, g))
