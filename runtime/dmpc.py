"""DMPC-P_F (17)-(23) for grid followers with horizon N = level − 1, on top of the command governor.

Decision variables ``z = [u_0 … u_{N−1}, p̄]``; nominal predictions ``x_{k+1} = A x_k + B u_k``.

* cost (17): Σ_k ‖p_k − s_k‖² + r‖u_k‖² + w‖p̄ − s_N‖², with ``s_k`` the follower's slot along the
  predecessor's assumed trajectory (16) (predecessor position plus the formation offset);
* (19) ``u_k ∈ U``; (20)-(21) every prediction inside the tightened moving terminal set,
  ``x_k − x̄ ∈ Ξ_0 ⊖ E_k`` with ``E_k = ⊕_{i<k} Aⁱ B_dD`` (the open-loop error after k steps), so
  the true next state lies in ``x̄ ⊕ Ξ_0`` whatever the disturbance;
* (13) ``x̄_{t−1} ∈ x̄ ⊕ Ξ_0``; the moving set inside a convex piece of the free space (step 24);
* (22)-(23) the moving set clear of every UAV in range (the same rows as the governor's).

Because the true state always ends in ``x̄_t ⊕ Ξ_0``, the governor (N = 0) is a feasible fallback
at the next step; when this QP is infeasible or its answer fails the explicit constraint check,
the agent applies the governor instead (counted as a fallback of kind ``dmpc``).

The QP is solved by DAQP (:mod:`.smallqp`: counted paths, OSQP as the fallback — the OSQP workspace
is set up once per (N, row budget) on first use and updated in place).
"""
from __future__ import annotations

import math
from operator import le as _le

import numpy as np

from .qp import le_all
from .smallqp import daqp_solve, solve_paths

MAX_EXTRA = 48          # rows budget for free-space and separation rows (padded with inactive rows)


def _dense_csc(M, upper=False):
    """CSC with every entry structural (upper triangle only for ``upper``), so that values can be
    updated in place with the same sparsity pattern whatever becomes zero."""
    import scipy.sparse as sp
    nr, nc = M.shape
    if upper:
        rows = [np.arange(0, j + 1) for j in range(nc)]
    else:
        rows = [np.arange(nr) for _ in range(nc)]
    indptr = np.concatenate([[0], np.cumsum([len(r) for r in rows])])
    indices = np.concatenate(rows)
    data = np.concatenate([M[r, j] for j, r in enumerate(rows)])
    return sp.csc_matrix((data, indices, indptr), shape=M.shape)


#: the attributes :func:`_constants` computes (constant for a (model, tube, N, r_u, w_term))
_SHARED = ("nz", "Phi", "Gam", "Sel", "h_tight", "Pq", "w", "fixed", "n_fixed", "_PhiS", "_GamS", "_H0Phi",
           "_hfix", "_hcheck", "_h0", "_HS", "_ubox", "_ub", "_lf", "_Lx", "_Ls")


def _frozen(v):
    """A read-only copy of v (an array, a list of arrays) — the tube's own arrays stay writable;
    numbers as they are."""
    if isinstance(v, np.ndarray):
        v = v.copy(order="K")                    # the same memory layout: the same BLAS kernels
        v.setflags(write=False)
    elif isinstance(v, list):
        v = [_frozen(a) for a in v]
    return v


class FollowerDMPC:
    """DMPC-P_F of horizon N for one agent (see the module docstring).

    Parameters
    ----------
    model : Model
    cg : Tube
    N : int
    r_u, w_term : float
        Input and terminal weights of the cost (17).
    cache : dict, optional
        Where the constant matrices are shared between agents (the team's): keyed by
        ``(id(model), id(cg), N, r_u, w_term)``, holding the model and tube themselves (so that a
        recycled id never matches) and the read-only arrays. Each agent keeps its own solver state
        (the OSQP workspace) in its own object. All shared arrays are read-only but the Hessian ``Pq``
        (DAQP takes it as a writable buffer and does not write it).
    """

    _ubox: np.ndarray                  # (one of _SHARED: set through __dict__ in __init__)

    w: float                      # (the shared constants of _SHARED, set from the cache below)
    _h0: np.ndarray
    _hcheck: np.ndarray
    _HS: np.ndarray

    def __init__(self, model, cg, N: int, r_u: float = 0.1, w_term: float = 1.0, cache: dict | None = None):
        self.m, self.cg, self.N = model, cg, N
        key = (id(model), id(cg), N, r_u, w_term)
        hit = None if cache is None else cache.get(key)
        if hit is None or hit[0] is not model or hit[1] is not cg:
            consts = _constants(model, cg, N, r_u, w_term)
            # all read-only but Pq: DAQP's interface takes the Hessian as a writable buffer (it does
            # not write it: tests/test_fastqp2.py checks that it is unchanged after solves)
            hit = (model, cg, {k: consts[k].copy(order="K") if k == "Pq" else _frozen(consts[k]) for k in _SHARED})
            if cache is not None:
                cache[key] = hit
        self.__dict__.update(hit[2])
        self.solver: object = None
        self._nu = model.B.shape[1]
        self._nm = N * self._nu
        self._2w = 2 * self.w                        # (2 w) s_N, as the cost (17) is written
        self._H0T = cg.H0.T
        # (X − S p̄) H0ᵀ by ndarray.dot when H0ᵀ is contiguous (then @'s bits; a strided view: not)
        self._dotT = self._H0T.flags.f_contiguous or self._H0T.flags.c_contiguous
        self._S = cg.S
        self._lows: dict = {}
        self._works: dict = {}
        self._ubox_l = self._ubox.tolist()
        self._h13 = self._h0 - 1e-7                  # (13) tightened for the solvers, like the other rows
        self._mHS = -self._HS                        # (13)'s rows in the check (the same layout as HS)
        self._mHS.setflags(write=False)
        self._hcheck_l = self._hcheck.ravel().tolist()   # the moving sets' bounds, row-major, as floats

    def _setup_osqp(self):
        """The OSQP workspace (fallback path, or OSQP as the primary solver), set up on first use."""
        import osqp
        Afull = np.vstack([self.fixed, np.zeros((MAX_EXTRA, self.nz))])
        self.solver = osqp.OSQP()
        self.solver.setup(P=_dense_csc(np.triu(self.Pq), upper=True), q=np.zeros(self.nz), A=_dense_csc(Afull),
                          l=-1e20 * np.ones(Afull.shape[0]), u=1e20 * np.ones(Afull.shape[0]), verbose=False,
                          eps_abs=1e-9, eps_rel=1e-9, polishing=False, max_iter=4000, warm_starting=True)

    def _osqp(self, lin, lf, uf, Ge, ge):
        """OSQP's answer on the padded workspace, or None (no room for the rows, or not solved)."""
        if len(ge) > MAX_EXTRA:
            return None
        if self.solver is None:
            self._setup_osqp()
        nm = self.N * self.m.B.shape[1]
        E = np.zeros((MAX_EXTRA, self.nz))
        E[: len(ge), nm:] = Ge
        ue = np.full(MAX_EXTRA, 1e20)
        ue[: len(ge)] = ge - 1e-7
        Afull = np.vstack([self.fixed, E])
        self.solver.update(q=lin, l=np.concatenate([lf, -1e20 * np.ones(MAX_EXTRA)]),
                           u=np.concatenate([uf, ue]), Ax=Afull.ravel(order="F"))
        res = self.solver.solve(raise_error=False)
        if res.info.status not in ("solved",):
            return None
        return res.x

    def _check(self, x, z, Ge, ge, pbar_prev, h13=None, Phx=None):
        """The explicit check of every constraint, without the solver's tolerance: (u_k ∈ U, the
        free-space and separation rows, every prediction in its tightened moving set, (13)
        ``x̄_{t−1} ∈ x̄ ⊕ Ξ_0``) -> predicted states (N, n), or None. ``h13``: (13)'s right-hand side
        ``h0 − HS p̄_{t−1}`` when the caller has it (the same product), ``Phx``: ``Φ x`` likewise.
        (``ndarray.dot`` for ``@``: the same bits with less overhead, tests/test_ctl_fast.py.)"""
        nm = self._nm
        if z is None or len(z) != self.nz:
            return None
        zl = np.asarray(z, float).tolist()  # finite, and |u| <= u_box entry by entry (exact tests)
        if not all(map(math.isfinite, zl)):
            return None
        if not all(map(_le, map(abs, zl), self._ubox_l)):       # abs(u_i) <= u_box_i, in order (zip's length)
            return None
        pbar = z[nm:]
        if not le_all(Ge.dot(pbar), ge):
            return None
        if h13 is None:
            h13 = self._h0 - self._HS.dot(pbar_prev)
        if not le_all(self._mHS.dot(pbar), h13):          # (13): (−HS) p̄ = −(HS p̄) bit for bit (up to a zero's sign)
            return None
        if Phx is None:
            Phx = self._PhiS.dot(x)
        X = (Phx + self._GamS.dot(z)).reshape(self.N, -1)
        # ((X − S p̄) H0ᵀ <= hcheck).all(), entry by entry in row-major order (a NaN fails either way)
        Y = X - self._S.dot(pbar)
        Y = Y.dot(self._H0T) if self._dotT else Y @ self._H0T
        if not all(map(_le, Y.ravel().tolist(), self._hcheck_l)):
            return None
        return X

    def solve(self, x, pbar_prev, slots, free_options, sep):
        """Return (u_0, p̄, predicted states (N, n)) or None when no option is solved and checked.

        Parameters
        ----------
        x : ndarray, shape (n,)
        pbar_prev : ndarray, shape (d,)
            The previous reference.
        slots : ndarray, shape (k, d), k >= N
            The slots s_1 … s_k along the predecessor's assumed trajectory (k = level − 1).
        free_options : list of (ndarray (k, d), ndarray (k,))
            Convex pieces of the free space, rows on p̄.
        sep : (ndarray (k, d), ndarray (k,))
            Separation and motion rows on p̄.
        """
        nm = self._nm
        slots = np.asarray(slots, float)
        lin = self._Lx.dot(x) - self._Ls.dot(slots[: self.N].ravel())
        lin[nm:] -= self._2w * slots[-1]            # the last slot given (s_{level−1} when N is capped)
        hsp = self._HS.dot(pbar_prev)               # (13): in the solver's rows and in the check
        Hx = self._H0Phi.dot(x)                     # the moving sets' rows: hfix − H0 Φ x
        Phx = self._PhiS.dot(x)                     # the check's Φ x, the same for every piece
        h13 = self._h0 - hsp
        Gs, gs = sep
        best = None
        for Gf, gf in free_options:
            Ge = np.concatenate([Gf, Gs])
            ge = np.concatenate([gf, gs])
            # this solver's DAQP arrays for these rows: the fixed rows' bounds (u_box, the moving
            # sets, (13)) and the extra rows written in place, the same values as one concatenation
            A, bu, Ae, bx, b13, be, lo = self._parts(len(ge))
            np.subtract(self._hfix, Hx, out=bx)
            np.subtract(self._h13, hsp, out=b13)
            Ae[...] = Ge
            np.subtract(ge, 1e-7, out=be)

            def check(z, Ge=Ge, ge=ge):
                X = self._check(x, z, Ge, ge, pbar_prev, h13, Phx)
                return None if X is None else (z, X)

            out = solve_paths(lambda A=A, bu=bu, lo=lo: daqp_solve(self.Pq, lin, A, bu, lo),
                              lambda bu=bu, Ge=Ge, ge=ge: self._osqp(lin, self._lf, bu[: self.n_fixed].copy(), Ge, ge),
                              check)
            if out is None:
                continue
            z, X = out
            if len(free_options) > 1:               # the cost only decides between pieces
                cost = (0.5 * z).dot(self.Pq).dot(z) + lin.dot(z)     # 0.5 * z @ Pq @ z (Pq: C-contiguous)
                if best is not None and not cost < best[0]:
                    continue
            else:
                cost = None
            best = (cost, z[: self._nu].copy(), z[nm:].copy(), X)
        return None if best is None else best[1:]

    def _work(self, k):
        """This solver's DAQP arrays for k extra rows: A (n_fixed + k, nz) with the fixed rows and
        the zero block of the extra rows set once (a solve writes only the extra rows' p̄ columns;
        DAQP does not write its inputs), and bu (n_fixed + k,) (those of :meth:`_parts`)."""
        return self._parts(k)[:2]

    def _parts(self, k):
        """:meth:`_work`'s ``(A, bu)`` with bu's input bounds (``u_box − 1e-9``, constant) set once,
        then the views a solve writes (the extra rows' p̄ block of A; bu's moving-set, (13) and
        extra parts) and the lower bounds (:meth:`_lower`), cached per k."""
        w = self._works.get(k)
        if w is None:
            nf, nm, nh = self.n_fixed, self._nm, self.N * len(self._h0)
            A = np.zeros((nf + k, self.nz))
            A[:nf] = self.fixed
            bu = np.empty(nf + k)
            bu[:nm] = self._ub
            w = self._works[k] = (A, bu, A[nf:, nm:], bu[nm:nm + nh], bu[nm + nh:nf], bu[nf:], self._lower(k))
        return w

    def _lower(self, k):
        """The lower bounds of the fixed rows and of k extra rows (−∞), as given to DAQP (read-only,
        cached per k, shared by the solvers with the same constants: one array per (N, k), so that
        :func:`~.smallqp.daqp_solve` keeps its clipped copy)."""
        lo = self._lows.get(k)
        if lo is None:
            hit = _LOWS.get((id(self._lf), k))
            if hit is None or hit[0] is not self._lf:
                lo = np.concatenate([self._lf, np.full(k, -np.inf)])
                lo.setflags(write=False)
                if len(_LOWS) > 1024:
                    _LOWS.clear()
                hit = _LOWS[(id(self._lf), k)] = (self._lf, lo)       # the constant kept: its id stays
            lo = self._lows[k] = hit[1]
        return lo


_LOWS: dict = {}        # (id of a shared _lf, k) -> (_lf, its lower bounds with k extra rows)


def _constants(model, cg, N, r_u, w_term):
    """The constant matrices of :class:`FollowerDMPC` (a dict of :data:`_SHARED`)."""
    c = _Bag()
    A, B = model.A, model.B
    n, m_ = B.shape
    d = model.dim
    nz = N * m_ + d
    c.nz = nz
    # prediction matrices: x_k = Φ_k x + Γ_k z  (k = 1..N)
    c.Phi, c.Gam = [], []
    Ak = np.eye(n)
    for k in range(1, N + 1):
        Ak = A @ Ak
        G = np.zeros((n, nz))
        for i in range(k):
            G[:, i * m_:(i + 1) * m_] = np.linalg.matrix_power(A, k - 1 - i) @ B
        c.Phi.append(Ak.copy())
        c.Gam.append(G)
    Sel = np.zeros((n, nz))
    Sel[:d, N * m_:] = np.eye(d)             # S p̄ as a map of z
    c.Sel = Sel
    # tightened moving sets Ξ_0 ⊖ E_k
    H0, h0 = cg.H0, cg.h0
    Bd, db = model.Bd, model.d_box
    c.h_tight = []
    shrink = np.zeros_like(h0)
    Ai = np.eye(n)
    for k in range(1, N + 1):
        shrink = shrink + np.abs(H0 @ Ai @ Bd) @ db
        Ai = A @ Ai
        c.h_tight.append(h0 - shrink - 1e-7)
    # cost: Σ ‖P Γ_k z + P Φ_k x − s_k‖² + r‖u‖² + w‖p̄ − s_N‖²
    Pq = np.zeros((nz, nz))
    Pp = model.P
    for G in c.Gam:
        Pq += 2 * (Pp @ G).T @ (Pp @ G)
    Pq[: N * m_, : N * m_] += 2 * r_u * np.eye(N * m_)
    Pq[N * m_:, N * m_:] += 2 * w_term * np.eye(d)
    c.Pq, c.w = Pq, w_term
    # constraint rows: inputs (N m), moving sets (N |H0|), (13) (|H0|), extra rows (padded)
    rows = [np.hstack([np.eye(N * m_), np.zeros((N * m_, d))])]
    for G in c.Gam:
        rows.append(H0 @ (G - Sel))
    rows.append(-H0 @ Sel)
    c.fixed = np.vstack(rows)
    c.n_fixed = c.fixed.shape[0]
    # the parts of the QP that do not depend on the step (stacked over k = 1..N)
    c._PhiS, c._GamS = np.vstack(c.Phi), np.vstack(c.Gam)
    c._H0Phi = np.vstack([H0 @ P for P in c.Phi])
    c._hfix = np.concatenate(c.h_tight)
    c._hcheck = np.array(c.h_tight) + 1e-7              # (N, |H0|): the check's bounds
    c._h0, c._HS = h0, H0 @ cg.S
    c._ubox = np.tile(model.u_box, N)
    c._ub = c._ubox - 1e-9
    c._lf = np.concatenate([-c._ubox + 1e-9, np.full(N * len(h0) + len(h0), -np.inf)])
    # linear cost: lin = Lx x − Ls vec(slots) (then −2w s_N on p̄)
    c._Lx = sum(2 * (Pp @ G).T @ (Pp @ P) for G, P in zip(c.Gam, c.Phi))
    c._Ls = np.hstack([2 * (Pp @ G).T for G in c.Gam])
    return c.__dict__


class _Bag:
    """An attribute namespace for :func:`_constants`."""
