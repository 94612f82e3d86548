"""One UAV: ``u, outbox = agent.step(measurement, inbox)`` — the protocol of docs/method.md §7.

Every step, in every mode, the agent either

* **moves**: a controller proposes (u, r) whose new reference r meets the certified separation
  rows (C) against every other UAV's disk, the motion bound (M) and the free space; or
* **holds**: r(t) = r(t−1) and u = K (x − r̄), which is always possible.

The inbox holds messages sent at earlier steps only; the agent never reads another agent's state.
"""
from __future__ import annotations

import math

import numpy as np

from .batch import evidence_pass, rows_pass
from .families import SCREEN
from .knowledge import Knowledge, Need, ages_of
from .messages import Assumed, HoldBatch, Message, Relay, put_rows
from .modes import Modes, closest_point
from .obstacles import obstacle_row
from .separation import bounds, certify_rows, isclose, motion_bounds, rowdot, rownorm

_HOLD: dict = {}


def _hold_batch(tube) -> HoldBatch:
    """The :class:`~.messages.HoldBatch` of a tube (its A + BK and S), one per tube object."""
    hit = _HOLD.get(id(tube))
    if hit is None or hit[0] is not tube:
        if len(_HOLD) > 64:
            _HOLD.clear()
        hit = _HOLD[id(tube)] = (tube, HoldBatch(tube.AK, tube.S))
    return hit[1]


def motion_step(delta: float, d: int) -> float:
    """The motion rows' half-width per axis, ``δ/√d`` (:func:`~.separation.motion_bounds`' ``s``)."""
    return float(delta / np.sqrt(d))


class StackedRows:
    """Every agent's rows (C) of a step stacked with its motion rows (M), as one array: agent k's
    block is its rows of the pre-step pass (:class:`~.batch.Rows`), then ``(I; −I)`` with the
    right-hand side ``(r + s, −(r − s))`` of its r(t−1) (``s = δ/√d``) — what ``Agent._rows``
    stacks for one agent without side promises (``np.concatenate`` of the same rows, the same
    elementwise IEEE operations on the same floats: the same bits), computed for all of them at
    once. The blocks are read-only views (the controllers copy the rows they use).

    Parameters
    ----------
    rows : Rows       the step's pre-step pass (entries grouped by agent: ``A``, ``G``, ``g``, ``off``)
    R : ndarray (L, d)   the agents' references r(t−1) (the ones the pass used)
    delta : float     δ
    """

    __slots__ = ("rows", "G", "g", "_ol", "_pl", "R", "_clear")

    #: below this many agents, each agent stacks its own rows (fewer calls: measured, the stacking of
    #: the whole step costs about as much as 8 agents' own)
    MIN = 16

    def __init__(self, rows, R, delta: float):
        L, d = R.shape
        m = 2 * d
        P = len(rows.g)
        n = P + m * L
        G = np.empty((n, d))
        g = np.empty(n)
        A = np.asarray(rows.A, np.int64)
        at = np.arange(P) + m * A                      # entry e of agent A[e]: after A[e] motion blocks
        put_rows(G, at, rows.G)                        # (G[at] = rows.G, as raw 8·d-byte items)
        g[at] = rows.g
        end = np.asarray(rows.off[1:], np.int64) + m * np.arange(1, L + 1)     # agent k's block ends here
        mv = (end - m)[:, None] + np.arange(m)          # (L, 2d): its motion rows
        E = np.vstack([np.eye(d), -np.eye(d)])
        put_rows(G, mv, E)
        s = motion_step(delta, d)
        g[mv] = np.concatenate([R + s, -(R - s)], axis=1)
        G.setflags(write=False)
        g.setflags(write=False)
        self.rows, self.G, self.g, self.R = rows, G, g, R
        self._ol = np.concatenate([[0], end]).tolist()
        self._pl = np.asarray(rows.off, np.int64).tolist()
        self._clear: tuple | None = None          # (team, tube, per agent: clear_of's answer)

    def of(self, k: int):
        """Agent k's part of the pass (:meth:`~.batch.Rows.of`) with its stacked rows ``(G, g)`` in
        place of its rows (C) (they are its first rows): ``(ids, ages, table columns, None, None, N,
        Q, (G, g), self, k)`` (views; the last two for :meth:`clear`), what :meth:`Agent.step` takes as
        ``batch``."""
        i, j = self._pl[k], self._pl[k + 1]
        a, b = self._ol[k], self._ol[k + 1]
        r = self.rows
        return (r.ids[i:j], r.ages[i:j], r.c[i:j], None, None, r.N[i:j], r.Q[i:j], (self.G[a:b], self.g[a:b]),
                self, k)

    def clear(self, k: int, T) -> bool:
        """Whether agent k's r(t−1) is provably far from every obstacle and outside every corridor
        region of team ``T`` (:func:`clear_of` for every agent of the step at once, on the first
        call; kept for the step)."""
        hit = self._clear
        if hit is None or hit[0] is not T or hit[1] is not T.tube:
            hit = self._clear = (T, T.tube, clear_of(T, self.R).tolist())
        return hit[2][k]


#: the region screens' absolute floor (:func:`clear_of`, ``Agent._free_options``): with subnormal rows or
#: products the relative margin SCREEN·M underflows to 0 while a product's rounding still errs by
#: 2⁻¹⁰⁷⁴; above the floor every such absolute error is far smaller than the margin (session 11's
#: review: a region row of 2⁻¹⁰⁷⁴ was screened out where the exact test kept the region)
SCREEN_FLOOR = 1e-300


def clear_of(T, R) -> np.ndarray:
    """A screen of :meth:`Agent._free_options` for references R (L, d) of team ``T``, (L,) bool:
    True where (a) the Euclidean distance from r to the bounding box of all obstacles' points is
    more than ``T.R`` by a relative 10⁻¹² (and finite), so that ``T.obstacles_near_list(r, T.R)`` —
    the gap of r to that box, or to each obstacle's own box inside it, each operation correctly
    rounded (a relative error of a few units of 2⁻⁵³ of the gap) — is empty; and (b) every corridor
    region ``(A, b)`` (:meth:`~.controllers.Tube.region_rows`) has a row with ``A_i r`` above ``b_i``
    by more than :data:`~.families.SCREEN` of ``Σ_k |A_ik r_k| + |b_i|`` plus :data:`SCREEN_FLOOR` — the margin of
    ``_free_options``' own screen: ``A.dot(r)`` in any order of summation is then above ``b_i`` too,
    so the exact test fails. Where True, ``_free_options`` finds no obstacle row and no region: its
    answer is the arena's piece and the exit rows alone. NaN or infinite data: False (the full
    computation decides). Nothing here is the answer itself: a False only means "compute"."""
    with np.errstate(invalid="ignore", over="ignore"):
        return _clear_of(T, np.asarray(R, float))


def _clear_of(T, R) -> np.ndarray:
    L, d = R.shape
    ok = np.ones(L, bool)
    if T.obstacles:
        lo, hi = (np.array(v) for v in T._ob_box)      # the box of all obstacles' points (the team's)
        G = np.maximum(np.maximum(lo - R, R - hi), 0.0)
        D = np.sqrt(np.einsum("ij,ij->i", G, G))
        rad = float(T.R)
        ok &= (D > rad + 1e-12 * abs(rad) + 1e-150) & (D < 1e150)
    tb = T.tube
    AR = np.abs(R)
    for cor in T.corridors:
        A, b = tb.region_rows(cor.region)
        A, b = np.asarray(A, float), np.asarray(b, float)
        V = R.dot(A.T) - b
        M = AR.dot(np.abs(A).T) + np.abs(b)
        ok &= (V > SCREEN * M + SCREEN_FLOOR).any(axis=1)
    return ok


class Agent:
    """One UAV's online controller.

    Parameters
    ----------
    uid : int
    team : Team
    x0 : ndarray (n,)   the start state (at rest on its start position: its first reference)
    """

    ASSUMED_HORIZON = 12

    def __init__(self, uid: int, team, x0):
        # heterogeneous teams (docs §7.7): the agent flies its own type's model, tube and families
        team = team.view(uid) if hasattr(team, "view") else team
        self.id, self.T = uid, team
        d = team.model.dim
        self.know = Knowledge(uid, team.starts)
        # against each other UAV (rows of the knowledge table): its δ_j, its tube radius, and the
        # pair shapes by its type (one group, the own shape, in a homogeneous team)
        if hasattr(team, "pair_constants"):
            self._delta_j, self._radius_j, self._groups = team.pair_constants(uid, self.know.ids)
        else:
            k = len(self.know.ids)
            self._delta_j, self._radius_j = np.full(k, team.delta), np.full(k, team.shape.radius)
            self._groups = [(team.shape, team.delta, np.ones(k, bool))]
        # Knowledge.near's filter: with the larger of the two δ and the largest pair reach (the
        # view's) it keeps every UAV that can constrain a move (scalars for a homogeneous team)
        self._near = (team.delta, team.reach)
        if getattr(team, "heterogeneous", False):
            self._near = (np.maximum(self._delta_j, team.delta), np.full(len(self.know.ids), team.reach))
        # how far from r(t−1) this step's filters can select a UAV never heard of (docs §7.3,
        # "compact tables"): those are made explicit in the table before the rows are built
        self._need = Need.of(team, self._delta_j, self._radius_j)
        self.modes = Modes(uid, team)
        self.r = np.asarray(x0, float)[:d].copy()
        self.r.setflags(write=False)        # a reference is never changed in place (shared, see step)
        self.t = 0
        self.log: list = []              # (t, kind, corridor)
        self.last = {}                   # what the simulator logs: action, certificates
        self._dmpc = {}                  # this agent's own DMPC solvers, by horizon
        self._qp = {}                    # this agent's own platoon QP workspaces, by corridor
        self.frozen = -1                 # promise: hold r up to this step (§7.2, step 6)
        self.sides: list = []            # promises (axis, b, until): axis·r >= b at every step <= until
        # a homogeneous team's rows and evidence are computed by the functions of the batched
        # passes (batch.py) with this one agent; a heterogeneous one's per type of the others here
        self._homog = not getattr(team, "heterogeneous", False)
        self._pass = None
        self._disk_rows = (np.zeros(0, int), np.zeros(0, int))     # table columns, logical rows (ids)
        self._regions: list | None = None     # per corridor: its region's rows on r and free-space piece
        self._hold: tuple | None = None  # (tube, its HoldBatch): its messages' assumed trajectories
        self._fb: dict = {}                      # _fallback's pieces, by corridor
        self._sblock: tuple | None = None        # _side_block's (Gm, the axes' bytes, the block)

    # ------------------------------------------------------------------ rows
    def _rows(self, pre=None):
        """Separation rows (C) and motion rows (M) on r; the disks used, for the evidence.

        ``pre``: this agent's part of the batched pre-step pass (:meth:`~.batch.Rows.of`), computed
        by the same function from the same data (its r(t−1), its table, the step); else computed
        here (a homogeneous team: :func:`~.batch.rows_pass` with this one agent). With an eighth
        item (:meth:`StackedRows.of`): its (C) and (M) rows already stacked, used when it has no side
        promise."""
        T = self.T
        k = self.know
        if pre is not None and len(pre) > 7:
            sides, t = self.sides, self.t
            if sides and any(p[2] < t for p in sides):
                sides = self.sides = [p for p in sides if p[2] >= t]
            ids, a, rows, _, _, N, Q, stacked = pre[:8]
            if not sides:
                self._disk_rows = (rows, None)
                return stacked, (ids, N, Q, a)
            m = 2 * len(self.r)                     # its rows (C): the stacked ones but the last 2d (M)
            pre = (ids, a, rows, stacked[0][:-m], stacked[1][:-m], N, Q)
        if pre is None:                # every implicit UAV a filter of this step can select, explicit
            k.materialise(self.r, self._need.before(self.t))
        if pre is None and self._homog:
            self._pass = rows_pass(self.t, self.r[None], k.cols[None], k.C[None], k.ts[None], k.fz[None],
                                   k.sa[None], k.sb[None], k.su[None], T.shape, T.delta, T.reach, T.alpha_min)
            pre = self._pass.of(0)
        if pre is not None:
            ids, a, rows, Gs, gs, N, Q = pre
            dense = None
        else:                                                   # heterogeneous: per type of the others
            dl, rc = self._near
            if np.ndim(dl):
                dl, rc = k.per_column(dl), k.per_column(rc)
            ids, _, a, rows = k.near(self.t, self.r, dl, rc, self._need.before(self.t))
            dense = k.dense_rows(rows)                          # the others' types: by logical row
            Gs, gs, N, Q = self._certify(k.C[rows], a, dense, k.sides(self.t, rows))
        self._disk_rows = (rows, dense)
        Gm, gm = motion_bounds(self.r, T.delta)         # (M), the right-hand side as floats
        t = self.t
        sides = self.sides
        if sides and any(p[2] < t for p in sides):
            sides = self.sides = [p for p in sides if p[2] >= t]
        if not sides:
            return (np.concatenate([Gs, Gm]), np.array(gs.tolist() + gm, float)), (ids, N, Q, a)
        # keep my own side promises (P): rows −axis·r <= −b (negations: exact)
        g = np.array(gs.tolist() + gm + [-p[1] for p in sides], float)
        return (np.concatenate([Gs, self._side_block(Gm, sides)]), g), (ids, N, Q, a)

    def _side_block(self, Gm, sides):
        """The rows (M) and (P) of :meth:`_rows` stacked, ``(Gm; −Gp)`` with ``Gp`` the promises' axes
        (rows), read-only; kept while the motion rows are the same array and the axes have the same
        bits (a platoon member renews its promise every step, on the same corridor axis, with another
        bound ``b``: the bounds are not in this block)."""
        key = tuple(p[0].tobytes() for p in sides)
        hit = self._sblock
        if hit is not None and hit[0] is Gm and hit[1] == key:
            return hit[2]
        Gp = np.array([p[0] for p in sides], float).reshape(len(sides), -1)
        B = np.concatenate([Gm, -Gp])
        B.setflags(write=False)
        self._sblock = (Gm, key, B)
        return B

    def _certify(self, C, a, rows, sides):
        """(C) against the UAVs of the given knowledge-table rows, one call per type of the others:
        the pair shape (σ_ij) and the other's δ_j (docs §7.7)."""
        k, d = len(rows), len(self.r)
        G, g, N, Q = np.zeros((k, d)), np.zeros(k), np.zeros((k, d)), np.zeros(k)
        for sh, dl, sel in self._groups:
            m = sel[rows]
            if m.any():
                sd = None if sides is None else tuple(np.asarray(x)[m] for x in sides)
                G[m], g[m], N[m], Q[m] = certify_rows(sh, self.r, C[m], a[m], self.T.alpha_min, dl, sd)
        return G, g, N, Q

    def _bounds(self, r, rows, N, Q):
        """The certified next-step distance bounds ``n·r − q − σ_ij(n)``, with each pair's σ_ij."""
        b = np.zeros(len(rows))
        for sh, _, sel in self._groups:
            m = sel[rows]
            if m.any():
                b[m] = bounds(sh, r, N[m], Q[m])
        return b

    def _fallback(self, cor):
        """The platoon's fallback to the governor in corridor ``cor``: its free-space piece ``(A, b −
        1e-6)`` with ``(A, b)`` the tube's :meth:`~.controllers.Tube.region_rows` of its region (the
        cached :meth:`~.controllers.Tube.free_rows`), and the target ``exit + 2 axis``; computed once
        per (tube, corridor, region) and kept read-only (the same values at every step: they depend
        on public, constant data only)."""
        tb = self.T.tube
        hit = self._fb.get(id(cor))
        if hit is None or hit[0] is not cor or hit[1] is not tb or hit[2] is not cor.region:
            d = self.T.model.dim
            A, b = tb.region_rows(cor.region)
            g = b - 1e-6
            target = cor.exit[:d] + 2.0 * cor.axis
            g.setflags(write=False)
            target.setflags(write=False)
            hit = self._fb[id(cor)] = (cor, tb, cor.region, (A, g), target)
        return hit[3], hit[4]

    def _free_options(self, clear: bool = False):
        """Convex pieces of the free space, as rows on r (already tightened by P Ξ_0).

        ``clear``: :func:`clear_of`'s True for r (no obstacle near, outside every region): the
        obstacle query and the regions' tests are then skipped (their answer: none)."""
        T, tb = self.T, self.T.tube
        Ga, ga = tb.arena_piece()                      # the arena's rows, tightened by 1e-6 (cached)
        r = self.r
        rows = rhs = None
        near = None if clear else T.obstacles_near_list(r, T.R)
        if near:
            rows, rhs = [Ga], []
            for k in near:
                ob = T.obstacles[k]
                q, inside = closest_point(ob, r)
                v = r - q
                nv = math.sqrt(v.dot(v))                # np.sqrt's value (both correctly rounded), as a float
                if inside or nv < 1e-9:                 # impossible while the hold set is clear (§7.3 e)
                    raise RuntimeError(f"UAV {self.id}: reference {r} inside obstacles[{k}]")
                if nv > T.R:
                    continue
                n, off = obstacle_row(ob, T.ob_normals[k], T.shape, r, v / nv)
                rows.append(-n[None, :])
                rhs.append(-off)
        agg = self.know.aggregated
        if agg and self.modes.mode in ("grid", "depart", "done"):
            # liveness only: keep a corridor exit clear while a team member has still to come out
            # (a row the current reference already violates is left out: safety never needs it)
            know = self.know
            for c, cor in enumerate(T.corridors):
                if c not in agg or len(know.exited.get(c, {})) >= T.n_uav:
                    continue
                d = T.model.dim
                e = cor.exit[:d]
                v = r - e
                nv = math.sqrt(v.dot(v))
                n = v / nv if nv > 1e-9 else cor.axis
                rr = cor.R_fin + T.shape.radius + T.alpha_min
                if n.dot(v) >= rr:
                    if rows is None:
                        rows, rhs = [Ga], []
                    rows.append(-n[None, :])
                    rhs.append(-(n.dot(e) + rr))
        # the arena alone: its cached (read-only) piece, the same values as stacked
        options = [(Ga, ga) if rows is None or len(rows) == 1 else
                   (np.concatenate(rows), np.concatenate([ga, np.array(rhs, float)]))]
        if clear:
            return options
        regions = self._regions
        if regions is None:            # the corridors' region rows and pieces (the tube's cached arrays)
            regions = self._regions = []
            for cor in T.corridors:    # (A, b, G, g, A and b as Python floats)
                A, b = tb.region_rows(cor.region)
                regions.append((A, b) + tb.region_piece(cor.region) + (A.tolist(), b.tolist()))
            self._region_last = [0] * len(regions)      # per region: the row that failed last
        if regions:
            last = self._region_last
            rl = r.tolist()
            d2 = len(rl) == 2
            if d2:
                r0, r1 = rl
            # a corridor's free region, while the hold set lies in it
            for j, (A, b, G, g, Al, bl) in enumerate(regions):
                # first the row that failed last time, in Python floats: when it is above its bound by
                # far more than any rounding of A r (SCREEN of its scale), the exact test fails too
                i = last[j]
                if d2:                  # the loop below, unrolled (0.0 + v = v but for the sign of a zero,
                    a0, a1 = Al[i]      # which no comparison below sees)
                    v, w = a0 * r0, a1 * r1
                    s, sa = v + w, abs(v) + abs(w)
                else:
                    s = sa = 0.0
                    for ak, rk in zip(Al[i], rl):
                        v = ak * rk
                        s += v
                        sa += abs(v)
                bi = bl[i]
                if s > bi + SCREEN * (sa + abs(bi)) + SCREEN_FLOOR:
                    continue
                for i, (v, bi) in enumerate(zip(A.dot(r).tolist(), bl)):    # le_all(A @ r, b) (.dot: @'s bits)
                    if not v <= bi:
                        last[j] = i
                        break
                else:
                    options.append((G, g))
        return options

    def _assumed(self, preds, r, batch: bool = True):
        """Assumed trajectory (16), (max(len(preds), H), d): the plan's positions, then the hold law
        towards r; computed on first use (:class:`~.messages.Assumed`: ``preds`` and ``r`` are not
        changed afterwards, so its value is the one computed here at once), and only as many of
        its first rows as are read when a follower reads a slice (``head``). A plan given as an
        array joins the tube's :class:`~.messages.HoldBatch` of this step: the first read computes
        the trajectories of all the step's messages together (the same values); ``batch=False``:
        not (its own rows, when read)."""
        a = Assumed(max(len(preds), self.ASSUMED_HORIZON), head=lambda k: self._assumed_now(preds, r, k))
        if batch and type(preds) is np.ndarray and preds.ndim == 2 and len(preds) and preds.dtype == np.float64:
            hb, tb = self._hold, self.T.tube
            if hb is None or hb[0] is not tb:
                hb = self._hold = (tb, _hold_batch(tb))
            hb[1].add(self.t, a, preds, r)
        return a

    def _assumed_now(self, preds, r, k):
        """The first ``k`` rows of :meth:`_assumed`'s array (each row depends on the ones before it
        only: the same values whatever ``k``)."""
        T, tb = self.T, self.T.tube
        d = T.model.dim
        if not len(preds):
            return np.repeat(r[None, :], k, axis=0)
        out = np.empty((k, d))
        m = min(k, len(preds))
        if isinstance(preds, np.ndarray) and preds.ndim == 2:
            out[:m] = preds[:m, :d]                     # P z, row by row (copies)
        else:
            for i, z in enumerate(preds[:m]):
                out[i] = z[:d]
        if k > len(preds):
            z, Sr = preds[-1], tb.S @ r
            AK = tb.AK
            for i in range(len(preds), k):              # z ← r̄ + (A + BK)(z − r̄): the hold law
                z = AK @ (z - Sr) + Sr
                out[i] = z[:d]
        return out

    def _evidence(self, disks, r_new):
        """Certified next-step distance bounds against every known UAV within the evidence radius:
        with the row's direction for the disks that had a row (C), the Euclidean one otherwise."""
        T = self.T
        k = self.know
        k.check_cover(r_new, self._need.after(self.t))         # made explicit before the rows (M: |Δr| <= δ)
        if self._homog:                        # the batched pass's function, with this one agent
            ids, b, a, _, _ = evidence_pass(self.t, r_new[None], k.cols[None], k.C[None], k.ts[None], k.fz[None],
                                         k.sa[None], k.sb[None], k.su[None], self._pass, T.shape, T.delta,
                                         T.shape.radius, T.comm)
            return {"ids": ids, "bound": b, "ages": a}
        ids, N, _, a = disks
        # the bound is recomputed from the knowledge (not taken from the rows): q is the largest n·ρ
        # over the other's set U — the disk's, or the side promise's when the row used its axis
        rows, dense = self._disk_rows
        Q = rowdot(N, k.C[rows]) + self._delta_j[dense] * a
        Sa, Sb, valid = k.sides(self.t, rows)
        use = valid & np.all(isclose(N, -Sa), axis=1) if len(rows) else np.zeros(0, bool)
        Q = np.where(use, np.minimum(Q, -Sb), Q)
        b = self._bounds(r_new, dense, N, Q)
        aa = ages_of(self.t, k.ts, k.fz)
        dj, rj = k.per_column(self._delta_j), k.per_column(self._radius_j)
        far = (rownorm(k.C - r_new) <= T.comm + (T.shape.radius + rj) + 1.0 + dj * aa)
        far[rows] = False
        fc = np.flatnonzero(far)
        fc = fc[np.argsort(k.cols[fc], kind="stable")]          # by id: the logical table's order
        Cf, af = k.C[fc], aa[fc]
        D = r_new[None, :] - Cf
        E = D / np.maximum(rownorm(D), 1e-12)[:, None]
        bf = self._bounds(r_new, k.dense_rows(fc), E, rowdot(E, Cf) + dj[fc] * af)
        return {"ids": np.concatenate([ids, k.cols[fc]]), "bound": np.concatenate([b, bf]),
                "ages": np.concatenate([a, af])}

    def _promise_side(self, axis, b):
        """Promise ``axis·r >= b`` for the next ``side_horizon`` steps; a promise it dominates
        (same axis, looser and shorter) is dropped, the others stay binding until they expire."""
        until = self.t + self.T.side_horizon
        al = axis.tolist()
        tol = [1e-8 + 1e-5 * abs(v) for v in al]       # np.allclose(p[0], axis), in Python floats

        def same_axis(a):
            return all(abs(u - v) <= tk for u, v, tk in zip(a.tolist(), al, tol))
        self.sides = [p for p in self.sides if not (p[1] <= b and p[2] <= until and same_axis(p[0]))]
        self.sides.append((axis.copy(), b, until))

    def _maybe_yield(self, disks, target):
        """Held because a row could not be met: if a UAV whose row fails at the current reference
        is in front of this one (towards its target), promise to hold for a few more steps, so that
        the one in front moves on exact knowledge of this reference (liveness only, §7.4). The
        length of the promise depends on the id, so that two UAVs that yield to each other do not
        retry in lock step."""
        T = self.T
        if self.t <= self.frozen or target is None:
            return
        ids, N, Q, a = disks
        slack = self._bounds(self.r, np.searchsorted(self.know.ids, ids), N, Q) - T.alpha_min
        C = self.know.centres(ids) if len(ids) else np.zeros((0, len(self.r)))
        D = C - self.r
        g = np.asarray(target, float) - self.r
        # in front: within 60 degrees of the direction to the target; or of a smaller id (two UAVs
        # side by side closer than σ + α_min + δ can neither move while the other's disk grows: the
        # larger id yields, so that the other moves on exact knowledge — issue 9, §7.8)
        ahead = D @ g > 0.5 * np.linalg.norm(D, axis=1) * np.linalg.norm(g)
        if np.any((slack < T.delta) & (ahead | (np.asarray(ids) < self.id))):
            self.frozen = self.t + T.yield_steps + self.id % 3

    # ------------------------------------------------------------------ the verb
    def step(self, x, inbox, batch=None):
        """One control step. Returns (u (m,), outbox Message).

        ``batch`` (the simulator's batched path, homogeneous teams): this agent's part of the
        pre-step pass (:meth:`~.batch.Rows.of`: its disks and rows (C), computed from its own
        r(t−1) and table by the function this step would call). The agent then leaves its
        evidence (``last``: ids, bound, ages) and its message's relay block to the post-step pass
        (:meth:`~.batch.Step.after`, from its own table and r(t)): the message carries an empty
        :class:`~.messages.Relay` that the pass fills before the message is sent. ``batch`` may also
        be :meth:`StackedRows.of`'s: the same part with its rows (C) and (M) stacked for the step."""
        T, md = self.T, self.modes
        d = T.model.dim
        x = np.asarray(x, float)
        if inbox.__class__ is not list or inbox:       # (the batched path: merged before the step)
            self.know.read(inbox)
        md.update(self.t, x, self.know, self.log)
        rows, disks = self._rows(batch)
        move, kind, preds, target = None, None, [], None
        if self.t <= self.frozen:
            pass                                        # my promise: hold (§7.2, step 6)
        elif md.mode == "platoon":
            cor = T.corridors[md.corridor]
            md.j = cor.index_of(x)
            if md.j >= 0:
                if md.corridor not in self._qp:
                    from .smallqp import DenseQP
                    self._qp[md.corridor] = DenseQP(T.model.B.shape[1] + d)
                res = T.platoon[md.corridor].move(x, md.j, rows, self._qp[md.corridor])
                if res is not None:
                    move, kind = res, "drhc"
            if move is None:
                self.log.append((self.t, "fallback_governor", md.corridor))
                piece, target = self._fallback(cor)
                r = T.governor.move(x, self.r, target, [piece], rows)
                if r is not None:
                    move, kind = (T.tube.hold(x, r), r), "governor"
        else:
            md.j = -1
            options = self._free_options(batch is not None and len(batch) > 9 and batch[8].clear(batch[9], T))
            if md.mode == "approach":
                target = md.queue_target(x, self.t, self.know)
            elif md.mode == "depart":
                target = md.depart_to
            elif md.mode == "done":
                target = T.goal[:d]
            elif md.level == 1:
                target = md.leader_target(x)
            else:
                target, slots = md.follower_slots(self.t, self.know, self.r)
                if target is None:                      # no formation to keep: fly the route
                    c = md.next_corridor()
                    target = T.corridors[c].entrance[:d] if c >= 0 else T.goal[:d]
                elif slots is not None:
                    N = min(md.level - 1, T.max_horizon)
                    if N not in self._dmpc:
                        self._dmpc[N] = T.dmpc(N)
                    sol = self._dmpc[N].solve(x, self.r, slots, options, rows)
                    if sol is not None:
                        move, kind, preds = (sol[0], sol[1]), "dmpc", sol[2]
                    else:
                        self.log.append((self.t, "fallback_dmpc", -1))
            if move is None:
                r = T.governor.move(x, self.r, target, options, rows)
                if r is not None:
                    move, kind = (T.tube.hold(x, r), r), "governor"
        if move is None:
            u, r_new, kind = T.tube.hold(x, self.r), self.r, "hold"       # r(t) = r(t−1): the same array
            self.log.append((self.t, "hold", md.corridor))
            self._maybe_yield(disks, target)
        else:
            u, r_new = move
            r_new.setflags(write=False)
        # r_new is read-only from here: the agent (self.r), its record (last) and its message share it
        # — a reference is never changed in place, so no copy is needed (nor is md.heading copied:
        # Modes never changes a heading in place either, it replaces it)
        axis = None
        if md.mode == "platoon":                        # never back along the corridor: a side promise
            axis = T.corridors[md.corridor].axis
        elif md.mode in ("grid", "done") and md.crossed and md.next_corridor() < 0:
            axis = T.final_axis                         # the last leg: never back towards the last exit
        if axis is not None:
            axis = np.asarray(axis, float)
            self._promise_side(axis, float(axis @ r_new))
        # the evidence: certified bounds against every disk considered (docs §7, /safety)
        if batch is None:
            self.last = {"action": kind, "ref": r_new, **self._evidence(disks, r_new)}
            relay = self.know.relay(self.t, r_new, T.relay_radius, T.relay_age, T.relay_max)
        else:                                           # filled by the post-step pass (batch.Step.after)
            self.last = {"action": kind, "ref": r_new}
            relay = Relay(None)
        self._pass = None
        self.r = r_new
        out = Message(self.id, self.t, x.copy(), r_new, md.mode, md.corridor, md.chain, md.j, md.level,
                      md.heading, self.know.events(), self._assumed(preds, r_new), relay, self.frozen,
                      self.sides[-1] if self.sides else None)
        self.t += 1
        return u, out
