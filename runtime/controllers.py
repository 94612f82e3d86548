"""The online controllers. Each proposes a *move*: an input u and a new reference r that meets the
commitment's constraints, or None. The agent then either applies the move or holds (§7).

* :class:`Tube` — the commitment every UAV keeps in every mode: its state lies in ``r̄ ⊕ Ξ_0``
  (``r̄ = [r, 0]``, Ξ_0 the grid's RPI set of ``A + BK``) and ``hold`` (u = K(x − r̄)) keeps it
  there for ever, inside ``U`` and ``X``.
* :class:`Governor` — grid, approach, departure, goal; also the platoon's move outside the family:
  the reference nearest a target with ``x ∈ r̄ ⊕ Ξ_0``; applies ``u = K (x − r̄)``.
* :class:`PlatoonStep` — DRHC-LF (30)-(32) coupled to the tube: u minimising
  ``‖A x + B u − c_{j−1}‖²_{P_{j−1}⁻¹}`` with ``A x + B u ∈ T_{j−1} ⊖ B_dD`` *and*
  ``A x + B u ∈ r̄ ⊕ (Ξ_0 ⊖ B_dD)`` for a new reference r, so that holding stays possible.
"""
from __future__ import annotations

import numpy as np

from .qp import FEAS_TOL, SMALL, _qconst, _walk2, le_all, qp2
from .separation import Shape
from .smallqp import TIGHTEN, DenseQP, solve_qp


class Model:
    """Plant data shared by the controllers (read-only)."""

    def __init__(self, A, B, Bd, u_box, d_box, dim, arena_lo, arena_hi, velocity_box=None, Ts=1.0):
        self.A, self.B, self.Bd = A, B, Bd
        self.velocity_box, self.Ts = velocity_box, Ts
        self.u_box, self.d_box, self.dim = u_box, d_box, dim
        self.P = np.eye(dim, A.shape[0])               # position selector
        self.PB, self.PBd, self.PA = self.P @ B, self.P @ Bd, self.P @ A
        self.arena_lo, self.arena_hi = arena_lo, arena_hi

    def dist_reach(self, n):
        """Support of the one-step disturbance displacement of a position along n."""
        return float(np.abs(n @ self.PBd) @ self.d_box)


class Tube:
    """The commitment's set: ``x ∈ r̄ ⊕ Ξ_0`` with Ξ_0 = {ξ : H0 ξ <= h0} RPI for A + BK.

    Parameters
    ----------
    model : Model
    K : ndarray (m, n)
    Xi0 : (H0 (k, n), h0 (k,))
    vertices : ndarray (v, n)   vertices of Ξ_0
    """

    def __init__(self, model: Model, K, Xi0, vertices):
        self.m, self.K = model, K
        self.H0, self.h0 = Xi0
        d, n = model.dim, model.A.shape[0]
        self.S = np.vstack([np.eye(d), np.zeros((n - d, d))])
        self.HS = self.H0 @ self.S
        self.AK = model.A + model.B @ K
        from .assumptions import tube_vertices
        self.vertices = tube_vertices(self.H0, self.h0, vertices)   # stored ∪ recomputed (Qhull)
        self.shape = Shape(self.vertices[:, :d])
        self.h_dist = np.abs(self.H0 @ model.Bd) @ model.d_box       # support of B_dD on H0's rows
        self.tol = 1e-9
        self._arena = None
        self._arena_piece = None
        self._regions: dict = {}

    def contains(self, x, r) -> bool:
        return bool(np.all(self.H0.dot(x - self.S.dot(r)) <= self.h0 + self.tol))

    def hold(self, x, r):
        """The input that keeps the state in ``r̄ ⊕ Ξ_0`` (K Ξ_0 ⊆ U by construction)."""
        return self.K.dot(x - self.S.dot(r))          # ndarray.dot: @'s bits, less overhead (tests/test_ctl_fast.py)

    def ext(self, a) -> float:
        """max over Ξ_0 of a·(position part)."""
        return float(self.shape.support(a)[0])

    def free_rows(self, A, b):
        """Rows on r for ``r + P Ξ_0 ⊆ {p : A p <= b}``."""
        return A, b - self.shape.support(A)

    def arena_rows(self):
        """:meth:`free_rows` of the arena box (the model's), cached: (G (2d, d), g (2d,))."""
        if self._arena is None:
            d, m = self.m.dim, self.m
            E = np.vstack([np.eye(d), -np.eye(d)])
            self._arena = self.free_rows(E, np.concatenate([m.arena_hi, -m.arena_lo]))
        return self._arena

    def arena_piece(self):
        """The free-space piece of the arena alone: :meth:`arena_rows` with the right-hand side
        tightened by 1e-6, cached (read-only arrays, (2d, d) and (2d,))."""
        if self._arena_piece is None:
            G, g = self.arena_rows()
            G, g = np.array(G), g - 1e-6
            G.setflags(write=False)
            g.setflags(write=False)
            self._arena_piece = (G, g)
        return self._arena_piece

    def region_rows(self, region):
        """:meth:`free_rows` of a corridor region ``(A, b)``, cached per region object."""
        return self._region(region)[1:3]

    def region_piece(self, region):
        """The free-space piece of a corridor region: the arena's rows and the region's, both
        tightened by 1e-6, ``(G (k, d), g (k,))``, cached per region object (read-only arrays)."""
        return self._region(region)[3:5]

    def _region(self, region):
        hit = self._regions.get(id(region))
        if hit is None or hit[0] is not region:
            A, b = self.free_rows(*region)
            Ga, ga = self.arena_rows()
            G, g = np.vstack([Ga, A]), np.concatenate([ga, b - 1e-6])
            G.setflags(write=False)
            g.setflags(write=False)
            hit = (region, A, b, G, g)
            self._regions[id(region)] = hit
        return hit


class Governor:
    """Reference governor: the reference nearest ``target`` with ``x ∈ r̄ ⊕ Ξ_0``, inside one of the
    free-space pieces, meeting the separation and motion rows."""

    def __init__(self, tube: Tube):
        self.tube = tube
        self._Q2 = 2 * np.eye(2)
        self._Q2.setflags(write=False)                  # constant (qp's Q⁻¹ cache keys on the object)
        self._Qd = 2 * np.eye(tube.m.dim)
        self._mHS = -tube.HS                            # the tube's rows on r (read-only)
        self._mHS.setflags(write=False)
        self._qc = _qconst(self._Q2)                    # (the walk's constants of Q)
        self._tpl: dict = {}        # (id of a read-only piece G, rows before it) -> (G, [−HS; 0; G])

    def _template(self, G, nb):
        """The read-only template ``[−HS; 0; G]`` of a piece ``G`` that cannot change (read-only,
        owning its data: the tube's cached pieces), with nb rows before G's, kept per (G, nb); None
        for any other G (its rows are written into a new array)."""
        if type(G) is not np.ndarray or G.flags.writeable or G.base is not None:
            return None
        t = np.zeros((nb + len(G), G.shape[1]))
        t[: len(self._mHS)] = self._mHS
        t[nb:] = G
        t.setflags(write=False)
        if len(self._tpl) > 256:
            self._tpl.clear()
        self._tpl[(id(G), nb)] = (G, t)                # G kept with it: its id is not reused
        return t

    def move(self, x, r_prev, target, free_options, rows):
        """Return the new reference (d,) or None.

        free_options : list of (G, g) rows on r (convex pieces of the free space, tightened)
        rows : (G, g) separation and motion rows on r (all of them must hold)
        """
        tb = self.tube
        d = len(r_prev)
        Gr, gr = rows
        nh = len(tb.h0)
        nb = nh + len(gr)
        best, best_cost = None, np.inf
        hx = tb.h0 - tb.H0.dot(x)                       # the same for every piece
        one = len(free_options) == 1                    # then no cost to compare
        target = np.asarray(target, float)
        if d == 2:
            # in z = r − r_prev the problem is centred: q = −2 (target − r_prev), in Python floats
            # (the same two IEEE operations per entry as on arrays)
            (t0, t1), (p0, p1) = target.tolist(), r_prev.tolist()
            q2 = (-2 * (t0 - p0), -2 * (t1 - p1))
        for G, g in free_options:
            # rows on r: x ∈ r̄ ⊕ Ξ_0 (−H0 S r <= h0 − H0 x), the separation and motion rows, the piece
            # [−HS; Gr; G]: a copy of the piece's kept template [−HS; 0; G] with Gr written, or the
            # three blocks written into a new array (the same values either way)
            t = None
            if not G.flags.writeable:
                hit = self._tpl.get((id(G), nb))
                t = hit[1] if hit is not None and hit[0] is G else self._template(G, nb)
            if t is not None:
                GG = t.copy()
                GG[nh:nb] = Gr
            else:
                GG = np.empty((nb + len(g), d))
                GG[:nh] = self._mHS
                GG[nh:nb] = Gr
                GG[nb:] = G
            gg = np.concatenate([hx, gr, g])
            if d == 2:
                # in z = r − r_prev the problem is centred: exact 2-variable QP
                gz = gg - GG.dot(r_prev)
                gz -= TIGHTEN
                if len(gz) <= SMALL:                    # qp2's own path, without its wrapper (G, g: float64)
                    z = _walk2(self._qc, self._Q2, q2[0], q2[1], GG, gz, FEAS_TOL)
                    if z is None:
                        continue
                    r = np.array([p0 + z[0], p1 + z[1]])     # r_prev + z, entry by entry
                else:
                    z = qp2(self._Q2, q2, GG, gz)
                    if z is None:
                        continue
                    r = r_prev + z
                if not le_all(GG.dot(r), gg):
                    continue
                if one:
                    return r
                e = r - target
                cost = float(e.dot(e))
            else:
                r = solve_qp(self._Qd, -2 * target, GG, gg)
                if r is None:
                    continue
                if one:
                    return r
                e = r - target
                cost = float(e @ e)
            if cost < best_cost:
                best, best_cost = r, cost
        return best

    def control(self, x, r):
        return self.tube.hold(x, r)


class PlatoonStep:
    """DRHC-LF one-step problem of a corridor, coupled to the tube (see the module docstring)."""

    def __init__(self, tube: Tube, corridor, w_ref: float = 0.1):
        self.tube, self.c, self.w = tube, corridor, w_ref
        A, b = tube.free_rows(*corridor.region)
        self.region = (A, b - 1e-6)
        self._cache: dict = {}
        self._tpl: dict = {}          # (k, extra rows) -> [G0; 0] (:meth:`_template`)

    def _parts(self, k):
        """The parts of the QP that depend only on the set index ``k = max(j − 1, 0)`` (cached):
        the cost Hessian, the rows on (u, r) other than the separation and motion rows, the maps
        from A x to their right-hand sides and from x to the linear cost."""
        if k not in self._cache:
            tb, m, c = self.tube, self.tube.m, self.c
            nu, d = m.B.shape[1], m.dim
            H, h = c.tightened[k]
            Z = np.zeros
            G = np.vstack([np.hstack([np.eye(nu), Z((nu, d))]), np.hstack([-np.eye(nu), Z((nu, d))]),
                           np.hstack([H @ m.B, Z((len(h), d))]),
                           np.hstack([tb.H0 @ m.B, -tb.HS]),
                           np.hstack([Z((len(self.region[1]), nu)), self.region[0]])])
            g0 = np.concatenate([m.u_box, m.u_box, h, tb.h0 - tb.h_dist, self.region[1]])
            # rows of g that subtract (H; H0) A x, zero elsewhere
            Hx = np.vstack([Z((2 * nu, m.A.shape[0])), H, tb.H0, Z((len(self.region[1]), m.A.shape[0]))])
            Pinv = c.shape_inv[k]
            PB = m.PB
            Q = np.zeros((nu + d, nu + d))
            Q[:nu, :nu] = 2 * (m.B.T @ Pinv @ m.B + self.w * PB.T @ PB)
            Q[:nu, nu:] = -2 * self.w * PB.T
            Q[nu:, :nu] = -2 * self.w * PB
            Q[nu:, nu:] = 2 * self.w * np.eye(d)
            # q = Lx x + Lc: 2 Bᵀ P⁻¹ (A x − c) + 2 w PBᵀ PA x ; −2 w PA x
            Lx = np.vstack([2 * m.B.T @ Pinv @ m.A + 2 * self.w * PB.T @ m.PA, -2 * self.w * m.PA])
            Lc = np.concatenate([-2 * m.B.T @ Pinv @ c.centers[k], np.zeros(d)])
            self._cache[k] = (Q + 1e-9 * np.eye(nu + d), G, g0, Hx, Lx, Lc)
        return self._cache[k]

    def _template(self, k, n, G0):
        """``[G0; 0]``: n zero rows below the rows ``G0`` of :meth:`_parts` ``(k)`` (read-only, cached per
        (k, n); a move copies it and writes its separation and motion rows into the zero block)."""
        t = self._tpl.get((k, n))
        if t is None:
            t = np.zeros((len(G0) + n, G0.shape[1]))
            t[: len(G0)] = G0
            t.setflags(write=False)
            self._tpl[(k, n)] = t
        return t

    def move(self, x, j, rows, qp=None):
        """Return (u, r) or None. ``j`` is the current set index (0: stay in T_0).

        rows : (G, g) separation and motion rows on r.
        qp : DenseQP, optional — the calling agent's own workspace (re-used between its steps).
        """
        m = self.tube.m
        nu = m.B.shape[1]
        k = max(j - 1, 0)
        Q, G0, g0, Hx, Lx, Lc = self._parts(k)
        Gr, gr = rows
        # [G0; 0 Gr]: a copy of the cached template [G0; 0 0] with Gr written (the same values)
        G = self._template(k, len(gr), G0).copy()
        G[len(g0):, nu:] = Gr
        g = np.concatenate([g0 - Hx.dot(m.A.dot(x)), gr])
        qp = qp or DenseQP(nu + m.dim)
        z = qp.solve(Q, Lx.dot(x) + Lc, G, g)
        if z is None:
            return None
        return z[:nu], z[nu:]
