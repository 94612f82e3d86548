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

The QP is solved by OSQP, set up once per (N, row budget) and updated in place every step.
"""
from __future__ import annotations

import numpy as np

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


class FollowerDMPC:
    def __init__(self, model, cg, N: int, r_u: float = 0.1, w_term: float = 1.0):
        self.m, self.cg, self.N = model, cg, N
        A, B = model.A, model.B
        n, m_ = B.shape
        d = model.dim
        nz = N * m_ + d
        self.nz = nz
        # prediction matrices: x_k = Φ_k x + Γ_k z  (k = 1..N)
        self.Phi, self.Gam = [], []
        Ak = np.eye(n)
        for k in range(1, N + 1):
            Ak = A @ Ak
            G = np.zeros((n, nz))
            for i in range(k):
                G[:, i * m_:(i + 1) * m_] = np.linalg.matrix_power(A, k - 1 - i) @ B
            self.Phi.append(Ak.copy())
            self.Gam.append(G)
        Sel = np.zeros((n, nz))
        Sel[:d, N * m_:] = np.eye(d)             # S p̄ as a map of z
        self.Sel = Sel
        # tightened moving sets Ξ_0 ⊖ E_k
        H0, h0 = cg.H0, cg.h0
        Bd, db = model.Bd, model.d_box
        self.h_tight = []
        shrink = np.zeros_like(h0)
        Ai = np.eye(n)
        for k in range(1, N + 1):
            shrink = shrink + np.abs(H0 @ Ai @ Bd) @ db
            Ai = A @ Ai
            self.h_tight.append(h0 - shrink - 1e-7)
        # cost: Σ ‖P Γ_k z + P Φ_k x − s_k‖² + r‖u‖² + w‖p̄ − s_N‖²
        Pq = np.zeros((nz, nz))
        Pp = model.P
        for G in self.Gam:
            Pq += 2 * (Pp @ G).T @ (Pp @ G)
        Pq[: N * m_, : N * m_] += 2 * r_u * np.eye(N * m_)
        Pq[N * m_:, N * m_:] += 2 * w_term * np.eye(d)
        self.Pq, self.w = Pq, w_term
        # constraint rows: inputs (N m), moving sets (N |H0|), (13) (|H0|), extra rows (padded)
        rows = [np.hstack([np.eye(N * m_), np.zeros((N * m_, d))])]
        for G in self.Gam:
            rows.append(H0 @ (G - Sel))
        rows.append(-H0 @ Sel)
        self.fixed = np.vstack(rows)
        self.n_fixed = self.fixed.shape[0]
        Afull = np.vstack([self.fixed, np.zeros((MAX_EXTRA, nz))])
        import osqp
        self.solver = osqp.OSQP()
        Pu = np.triu(Pq)
        self.solver.setup(P=_dense_csc(Pu, upper=True), q=np.zeros(nz), A=_dense_csc(Afull),
                          l=-1e20 * np.ones(Afull.shape[0]), u=1e20 * np.ones(Afull.shape[0]), verbose=False,
                          eps_abs=1e-9, eps_rel=1e-9, polishing=False, max_iter=4000, warm_starting=True)

    def solve(self, x, pbar_prev, slots, free_options, sep):
        """Return (u_0, p̄, predicted states (N, n)) or None when no option is solved and checked."""
        m, N = self.m, self.N
        m_ = m.B.shape[1]
        H0, h0 = self.cg.H0, self.cg.h0
        lin = np.zeros(self.nz)
        for k, G in enumerate(self.Gam):
            lin += 2 * (m.P @ G).T @ (m.P @ (self.Phi[k] @ x) - slots[k])
        lin[N * m_:] += -2 * self.w * slots[-1]
        upper = [np.tile(m.u_box, N) - 1e-9]
        lower = [-np.tile(m.u_box, N) + 1e-9]
        for k in range(N):
            upper.append(self.h_tight[k] - H0 @ (self.Phi[k] @ x))
            lower.append(-np.inf * np.ones(len(h0)))
        upper.append(h0 - H0 @ (self.cg.S @ pbar_prev))
        lower.append(-np.inf * np.ones(len(h0)))
        uf, lf = np.concatenate(upper), np.concatenate(lower)
        best = None
        for Gf, gf in free_options:
            Ge = np.vstack([Gf, sep[0]])
            ge = np.concatenate([gf, sep[1]])
            if len(ge) > MAX_EXTRA:
                return None
            E = np.zeros((MAX_EXTRA, self.nz))
            E[: len(ge), N * m_:] = Ge
            ue = np.full(MAX_EXTRA, 1e20)
            ue[: len(ge)] = ge - 1e-7
            Afull = np.vstack([self.fixed, E])
            self.solver.update(q=lin, l=np.concatenate([lf, -1e20 * np.ones(MAX_EXTRA)]),
                               u=np.concatenate([uf, ue]), Ax=Afull.ravel(order="F"))
            res = self.solver.solve(raise_error=False)
            z = res.x
            if res.info.status not in ("solved",) or z is None or not np.all(np.isfinite(z)):
                continue
            # explicit check of every constraint, without the solver's tolerance
            ok = np.all(np.abs(z[: N * m_]) <= np.tile(m.u_box, N))
            ok &= bool(np.all(Ge @ z[N * m_:] <= ge))
            preds = []
            for k in range(N):
                xk = self.Phi[k] @ x + self.Gam[k] @ z
                ok &= bool(np.all(H0 @ (xk - self.cg.S @ z[N * m_:]) <= self.h_tight[k] + 1e-7))
                preds.append(xk)
            if not ok:
                continue
            cost = 0.5 * z @ self.Pq @ z + lin @ z
            if best is None or cost < best[0]:
                best = (cost, z[:m_].copy(), z[N * m_:].copy(), np.array(preds))
        return None if best is None else best[1:]
