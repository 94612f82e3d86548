"""The two online controllers, each with one verb, ``solve``: both are exact two-variable QPs.

* :class:`CommandGovernor` — grid and approach modes (METHOD §2, leader with N = 0): picks the
  equilibrium x̄_t = [p̄, 0] nearest a target with x(t) ∈ x̄_t ⊕ Ξ_0, x̄_{t−1} ∈ x̄_t ⊕ Ξ_0 (13), the
  whole moving terminal set inside the convexified free space, and the nominal successor clear of
  the other UAVs; applies u = K (x − x̄_t).
* :class:`OneStep` — DRHC-LF (30)-(32): u minimising ‖A x + B u − c_{j−1}‖²_{P_{j−1}⁻¹} subject to
  A x + B u ∈ T_{j−1} ⊖ B_dD, u ∈ U, and the separation halfspaces.
"""
from __future__ import annotations

import numpy as np

from .qp import lp2, qp2


def maximin(G, g, S, r, box):
    """``argmax_u min_i (r_i − S_i u)`` s.t. ``G u <= g``, ``|u| <= box`` (an LP in (u, s)), or None."""
    from scipy.optimize import linprog
    m = G.shape[1]
    A = np.vstack([np.hstack([G, np.zeros((len(g), 1))]), np.hstack([S, np.ones((len(r), 1))])])
    b = np.concatenate([g, r])
    res = linprog(np.r_[np.zeros(m), -1.0], A_ub=A, b_ub=b,
                  bounds=[(-v, v) for v in box] + [(None, None)], method="highs")
    return res.x[:m] if res.status == 0 else None


class Model:
    """Plant data shared by the controllers (read-only)."""

    def __init__(self, A, B, Bd, u_box, d_box, dim, arena_lo, arena_hi, velocity_box=None, Ts=1.0):
        self.A, self.B, self.Bd = A, B, Bd
        self.velocity_box, self.Ts = velocity_box, Ts
        self.u_box, self.d_box, self.dim = u_box, d_box, dim
        self.P = np.eye(dim, A.shape[0])               # position selector
        self.PB, self.PBd, self.PA = self.P @ B, self.P @ Bd, self.P @ A
        self.arena_lo, self.arena_hi = arena_lo, arena_hi
        m = B.shape[1]
        self.Ubox = (np.vstack([np.eye(m), -np.eye(m)]), np.tile(u_box, 2))

    def reach(self, k: int):
        """(M, w) with ``P A^k`` and the stacked ``[P Aⁱ B, P Aⁱ B_d]_{i<k}`` and their box weights:
        a position's k-step prediction is ``M x`` and its spread along n is ``|n G| w`` (cached)."""
        cache = self.__dict__.setdefault("_reach", {})
        if k not in cache:
            Ai = [np.linalg.matrix_power(self.A, i) for i in range(k + 1)]
            G = np.hstack([self.P @ Ai[i] @ M for i in range(k) for M in (self.B, self.Bd)])
            w = np.concatenate([v for i in range(k) for v in (self.u_box, self.d_box)])
            cache[k] = (self.P @ Ai[k], G, w)
        return cache[k]

    def dist_reach(self, n):
        """Support of the one-step disturbance displacement of a position along n."""
        return float(np.abs(n @ self.PBd) @ self.d_box)

    def input_reach(self, n):
        return float(np.abs(n @ self.PB) @ self.u_box)


def separation_rows(model, p_next_lin, n_list, r_list):
    """Rows ``G z <= g`` for ``n·p⁺(z) >= r`` with ``p⁺(z) = c + M z`` given as (c, M)."""
    c, M = p_next_lin
    if not n_list:
        return np.zeros((0, M.shape[1])), np.zeros(0)
    N = np.array(n_list)
    return -(N @ M), N @ c - np.array(r_list)


class CommandGovernor:
    def __init__(self, model: Model, K, Xi0, Xi0_vertices):
        self.m, self.K = model, K
        self.H0, self.h0 = Xi0
        self.V0 = Xi0_vertices
        d = model.dim
        self.S = np.vstack([np.eye(d), np.zeros((model.A.shape[0] - d, d))])
        self.HS = self.H0 @ self.S
        self.AK = model.A + model.B @ K

    @property
    def radius(self) -> float:
        """ρ: every position of x̄ ⊕ Ξ_0 lies within ρ of p̄."""
        return float(np.max(np.linalg.norm(self.V0[:, : self.m.dim], axis=1)))

    def ext(self, n):
        """max over Ξ_0 of n·(position part)."""
        return float(np.max(self.V0[:, : self.m.dim] @ n))

    def next_position(self, x):
        """The nominal next position as an affine map of p̄: (c, M) with p⁺ = c + M p̄."""
        m = self.m
        return m.P @ (self.AK @ x), -(m.PB @ self.K @ self.S)

    def admissible(self, x, pbar):
        return bool(np.all(self.H0 @ (x - self.S @ pbar) <= self.h0 + 1e-9))

    def entry_point(self, x):
        """An equilibrium p̄ with x − [p̄, 0] ∈ Ξ_0 (nearest to x's position), or None."""
        return qp2(2 * np.eye(self.m.dim), -2 * (self.m.P @ x), -self.HS, self.h0 - self.H0 @ x)

    def solve(self, x, pbar_prev, target, free_options, sep):
        """Return (p̄, status) with status "ok", or "fallback" when p̄_{t−1} had to be kept.

        free_options : list of (G, g) on p̄ (each a convex piece of the free space, already
            tightened by Ξ_0's extent); the best feasible piece wins (METHOD §2: two convex solves).
        sep : (G, g) separation rows on p̄.
        """
        base_G = np.vstack([-self.HS, -self.HS, sep[0]])
        base_g = np.concatenate([self.h0 - self.H0 @ x, self.h0 - self.HS @ pbar_prev, sep[1]])
        Q, q = 2 * np.eye(self.m.dim), -2 * np.asarray(target, float)
        best, best_cost = None, np.inf
        for G, g in free_options:
            p = qp2(Q, q, np.vstack([base_G, G]), np.concatenate([base_g, g]))
            if p is not None:
                cost = float(np.sum((p - target) ** 2))
                if cost < best_cost:
                    best, best_cost = p, cost
        if best is None:
            return pbar_prev.copy(), "fallback"
        return best, "ok"

    def control(self, x, pbar):
        u = self.K @ (x - self.S @ pbar)
        return np.clip(u, -self.m.u_box, self.m.u_box)


class OneStep:
    def __init__(self, model: Model, corridor):
        self.m, self.c = model, corridor
        # per-set constants of (30)-(32), computed once at load time, not in the loop
        corridor.HB = [H @ model.B for H, _ in corridor.tightened]
        corridor.BPB = [2 * model.B.T @ P @ model.B for P in corridor.shape_inv]

    def next_position(self, x):
        return self.m.PA @ x, self.m.PB

    def solve(self, x, j, sep, axis):
        """Return (u, status): "terminal", "ok", "fallback" (separation dropped: the set-based move
        furthest behind along the axis) or "infeasible"."""
        m, c = self.m, self.c
        if j == 0:
            u = c.F @ (x - c.exit)
            return np.clip(u, -m.u_box, m.u_box), "terminal"
        H, h = c.tightened[j - 1]
        G, g = c.HB[j - 1], h - H @ (m.A @ x)
        Pinv = c.shape_inv[j - 1]
        Q = c.BPB[j - 1]
        q = 2 * m.B.T @ Pinv @ (m.A @ x - c.centers[j - 1])
        u = qp2(Q, q, np.vstack([G, sep[0]]), np.concatenate([g, sep[1]]), box=m.u_box)
        if u is not None:
            return u, "ok"
        # METHOD §3 fallback. Separation cannot be met together with the set constraint: take the
        # set-feasible move with the largest worst-case separation slack (max s s.t. the set rows,
        # sep_i(u) + s <= 0, |u| <= U); with no separation row, the move furthest behind.
        if len(sep[1]):
            u = maximin(G, g, sep[0], sep[1], m.u_box)
            if u is not None:
                return u, "fallback"
        u = lp2(axis @ m.PB, G, g, box=m.u_box)
        if u is not None:
            return u, "fallback"
        return np.clip(c.F @ (x - c.exit), -m.u_box, m.u_box), "infeasible"
