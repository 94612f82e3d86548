"""The batched path of the simulator (issue 9): work of many agents in one vectorised call.

Each agent's result still depends only on its own table, its own inbox and its own reference; the
batched call merely does all agents' work at once on team-wide arrays (:class:`~.knowledge.Store`,
row a: agent a's table). The passes (docs/method.md §7.8):

* :func:`merge_inboxes` — step 1 of the protocol (docs §7.2): freshest-wins over every delivery of
  the step, the latest message of every sender, the event logs; bit-identical to every agent
  calling ``Knowledge.read`` on its own inbox;
* :func:`rows_pass` — before the step: the disks near each agent and its rows (C), from its r(t−1)
  and its table (``Agent._rows`` calls the same function with its one agent);
* :func:`evidence_pass`, :func:`relay_pass` — after the step: each agent's certified bounds
  (``Agent.last``, /safety) and its message's relay block, from its r(t) and its table
  (``Agent._evidence`` and ``Knowledge.relay`` call the same functions with one agent).

:class:`Step` runs the last three around the agents' steps (homogeneous teams only: a
heterogeneous team's agents compute them per type themselves). Every value is computed entry by
entry (:mod:`~.separation`'s row-wise arithmetic), so one agent alone and the whole team give the
same bits (``tests/test_batch.py``). Large calls take compiled loops for the passes' selections
(:mod:`~.kernels_pass`, numba, when installed; the same bits: ``tests/test_pass_kernels.py``); small
ones (at most :data:`SMALL_CELLS` table cells: a handful of UAVs, or one agent's table) compute entry
by entry on Python floats, with the numpy code's IEEE operations in its order (the same bits:
``tests/test_small_passes.py``), without numpy's per-call overhead.
"""
from __future__ import annotations

import math

import numpy as np

from . import kernels, kernels_merge, kernels_pass
from .knowledge import (
    RELAY_MAX,
    Need,
    Work,
    _dists,
    _relay_cols,
    ages_of,
    by_id,
    freshest,
    near_mask,
    pack_relays,
    relay_select,
    table_dist,
)
from .messages import pack_blocks
from .separation import DOTS, _dot, _lists, _width, bounds, certify_list, certify_rows, isclose, rowdot, rownorm


def merge_inboxes(store, knows, R, S, TS, messages, compiled=None) -> None:
    """Merge the deliveries of one step into every receiver's table, as ``Knowledge.read`` would.

    Parameters
    ----------
    store : Store            the team-wide tables (every ``knows[a]`` attached to row a)
    knows : list of Knowledge (L,)
    R, S, TS : ndarray (k,) int   receiver rows, sender rows, sending steps, sorted by (R, S, TS)
                             (``Network.due``): the order in which ``read`` merges an inbox
    messages : ndarray (k,) object   the message of each delivery
    compiled : bool, optional   True: the compiled merge (:func:`~.kernels_merge.merge`, numba
                             required); False: the numpy code below (the reference); None (default):
                             compiled when ``kernels_merge.use`` says so (numba available, and a
                             big step, or enough merged on numpy so far, or a compiled kernel already
                             ran in this process: docs §7.8, "compiled merge"). The same Store either way.
                             On numpy, None merges a small step (at most ``SMALL_MERGE`` deliveries,
                             ``kernels_merge.SMALL_ENTRIES`` entries) on Python ints
                             (:func:`~.kernels_merge.merge_small`) unless that declines it.
    """
    if not len(R):
        return
    small = compiled is None and len(R) <= SMALL_MERGE
    if compiled is None:        # (the size test first: below it, numba is not even imported)
        compiled = kernels_merge.use(len(R))
    if compiled:
        kernels_merge.merge(store, knows, R, S, TS, messages)
        return
    if small and kernels_merge.merge_small(store, knows, R, S, TS, messages):
        return                  # (a small step merged on Python ints: the same Store as below)
    L = store.L
    d = store.C.shape[2]
    Rl = R * (L + 1)
    rs = Rl + S                                  # the (receiver, sender) cells of the map (L + 1 wide)
    if len(R) <= SMALL_MERGE:
        # few deliveries: every delivery's entries one after the other (merge order), no padding
        msgs = messages.tolist()
        blocks = [m._block for m in msgs]
        blen = np.fromiter(map(len, blocks), np.int64, len(blocks))
        Bd = np.concatenate(blocks)
        Re = np.repeat(R, blen)                  # the receiver of every entry
        at = Re * (L + 1) + store.row_of_uid[Bd[:, 0].astype(np.int64)]
        Te = Bd[:, 1].astype(np.int64)
        live = np.flatnonzero(Te > store.tsm.reshape(-1)[at])
        ar, tl = at[live], Te[live]
        Rlive = Re[live]
        nev = np.fromiter((len(m.events) for m in msgs), np.int64, len(msgs))
    else:
        # the distinct messages of the step and their packed entries (own first, then relayed), padded
        # to W rows each: slot (message, w); a pad slot is about no UAV (row −1)
        mid = TS * L + S
        _, first, inv = np.unique(mid, return_index=True, return_inverse=True)
        blocks = [messages[k]._block for k in first.tolist()]
        blen = np.fromiter((len(b) for b in blocks), np.int64, len(blocks))
        W = int(blen.max())
        B = np.concatenate(blocks)
        slot = np.repeat(np.arange(len(blocks)) * W - offsets(blen)[:-1], blen) + np.arange(len(B))
        Bp = np.zeros((len(blocks) * W, B.shape[1]))
        Bp[slot] = B
        # (int32: half the memory traffic of the (k, W) arrays below; rows, cells and steps fit)
        urow = np.full(len(blocks) * W, -1, np.int32)
        urow[slot] = store.row_of_uid[B[:, 0].astype(np.int64)]
        tsp = np.full(len(blocks) * W, -1, np.int32)
        tsp[slot] = B[:, 1].astype(np.int64)
        # every delivery's W slots, in merge order (receiver, sender, step, entry): (k, W)
        # (np.take: a row gather several times faster than fancy indexing; the same values)
        U, Te = np.take(urow.reshape(-1, W), inv, axis=0), np.take(tsp.reshape(-1, W), inv, axis=0)
        Rc = R.astype(np.int32)[:, None]
        # older entries can never win: the test against the step of every (receiver, UAV) cell, from the
        # int32 mirror ``tsm`` of the steps (−1: implicit; a pad slot, U = −1, reads the previous row's
        # column L, always −1 like its Te; the receiver's own cell is 2³¹ − 1: never beaten)
        at = Rc * np.int32(L + 1)
        at = at + U
        live = np.flatnonzero(Te > np.take(store.tsm.reshape(-1), at))
        Te, at = Te.reshape(-1), at.reshape(-1)
        ar, tl = np.take(at, live), np.take(Te, live)
        Rlive = R[live // W]
        nev = np.fromiter((len(messages[k].events) for k in first.tolist()), np.int64, len(first))[inv]
    col = store.pos.reshape(-1)[ar]
    # a live entry about an implicit UAV (ts >= 0 beats its −1), and every sender, make their cell
    # explicit first (with the implicit values: the merge then runs on explicit cells only)
    imp = np.flatnonzero(col < 0)
    sc = store.pos.reshape(-1)[rs] < 0
    if len(imp) or sc.any():
        store.insert(np.concatenate([Rlive[imp], R[sc]]), np.concatenate([ar[imp] % (L + 1), S[sc]]))
        col[imp] = store.pos.reshape(-1)[ar[imp]]
    K = store.K
    cl = Rlive * K + col                                  # the live entries' cells of the (n, K) tables
    cur = store.ts.reshape(-1)
    g = tl > cur[cl]                                      # (the same test on the table: tsm is a lower bound)
    if not g.all():
        live, cl, tl, ar = live[g], cl[g], tl[g], ar[g]
    if store.scratch is None or len(store.scratch[0]) != cur.size:
        store.scratch = (np.empty(cur.size, np.int64), np.empty(cur.size, np.int64))
    sel = freshest(cl, tl, cur, store.scratch, np.arange(len(cl)))      # (in slot order: merge order)
    if len(sel):
        e = live[sel]
        c = cl[sel]
        b = Bd[e] if len(R) <= SMALL_MERGE else np.take(Bp, inv[e // W] * W + e % W, axis=0)
        store.C.reshape(-1, d)[c] = b[:, 4:4 + d]
        store.ts.reshape(-1)[c] = tl[sel]
        store.fz.reshape(-1)[c] = b[:, 2]
        store.sa.reshape(-1, d)[c] = b[:, 4 + d:4 + 2 * d]
        store.sb.reshape(-1)[c] = b[:, -1]
        store.su.reshape(-1)[c] = b[:, 3]
        store.tsm.reshape(-1)[ar[sel]] = tl[sel]
    # the latest message of each sender
    lc = R * K + store.pos.reshape(-1)[rs]
    lt = store.lt.reshape(-1)
    if TS[0] == TS[-1] and (TS == TS[0]).all() and (rs[1:] != rs[:-1]).all():
        # one sending step, every (receiver, sender) once (rs sorted: repeats are neighbours):
        # every cell has one delivery, freshest's answer is the deliveries newer than the cell
        sel = np.flatnonzero(TS > lt[lc])
    else:
        sel = freshest(lc, TS, lt, store.scratch)
    if len(sel):
        lt[lc[sel]] = TS[sel]
        store.lm.reshape(-1)[lc[sel]] = messages if len(sel) == len(messages) else messages[sel]
    # event logs: only deliveries that carry events the receiver has not applied from that sender
    new = np.flatnonzero(nev > store.sn.reshape(-1)[lc])
    for k in new.tolist():
        knows[int(R[k])].merge_events(messages[k])


#: a step of at most this many deliveries is merged entry by entry of every delivery (no padding,
#: no search for the distinct messages); above, the distinct messages' blocks are padded to one
#: width and gathered per delivery. Either way the same merge: the entries in merge order.
#: Measured (grid runs, 20 steps, CPU ms per step of the merge, entry by entry / padded): 18
#: deliveries (the reference mission) 0.09 / 0.16, 240 (L = 16) 0.21 / 0.24, 376 (L = 20) 0.31 / 0.28
SMALL_MERGE = 256


# ------------------------------------------------------------------ the pre-step pass: rows (C)
class Rows:
    """Every agent's disks and separation rows (C) of one step, as flat arrays grouped by agent.

    Entry e is agent ``A[e]``'s table column ``c[e]``; agent k's entries are ``off[k]:off[k+1]``, in
    table order (what ``Knowledge.near`` returns).

    Attributes
    ----------
    A, c : ndarray (P,) int     agent, table column
    ids : ndarray (P,) int      the other UAV's id
    ages : ndarray (P,) int     effective ages
    G, g, N, Q : ndarray (P, d), (P,), (P, d), (P,)   ``certify_rows``' output
    keep : ndarray (n, K) bool  the near filter
    off : ndarray (n + 1,) int
    """

    __slots__ = ("A", "c", "ids", "ages", "G", "g", "N", "Q", "keep", "off", "_ol", "small", "_tl")

    def __init__(self, A, c, ids, ages, G, g, N, Q, keep, off=None):
        self.A, self.c, self.ids, self.ages, self.G, self.g, self.N, self.Q, self.keep = \
            A, c, ids, ages, G, g, N, Q, keep
        self.off = offsets(np.bincount(A, minlength=len(keep))) if off is None else off
        self._ol: list | None = None
        self.small = False              # True: computed by the small path (the work arrays' ages not written)
        self._tl: list | None = None     # the small path's tables as lists and every row's ages (Step.after)

    def of(self, k: int):
        """Agent k's part: ``(ids, ages, table columns, G, g, N, Q)``, views."""
        ol = self._ol
        if ol is None:                  # (the offsets as Python ints, once: L calls a step)
            ol = self._ol = self.off.tolist()
        s = slice(ol[k], ol[k + 1])
        return self.ids[s], self.ages[s], self.c[s], self.G[s], self.g[s], self.N[s], self.Q[s]


def rows_pass(t: int, R, uid, C, ts, fz, sa, sb, su, shape, delta: float, reach: float, alpha_min: float,
              work=None, cnt=None, compiled=None, order=None) -> Rows:
    """The disks near each of n agents and their rows (C) (docs §7.2 steps 2–3), entry by entry.

    Agent k's rows depend only on its reference ``R[k]`` (r(t−1)) and its own table (row k of the
    table arrays, after its inbox merge): the same function computes one agent's rows
    (``Agent._rows``, n = 1) and the whole team's (the batched path), with the same bits
    (:mod:`~.separation` computes every row from its own data only).

    Parameters
    ----------
    t : int
    R : ndarray (n, d)          references r(t−1)
    uid : ndarray (n, K) int    the id of every table column
    C : ndarray (n, K, d); ts, fz, su : ndarray (n, K) int; sa : (n, K, d); sb : (n, K)   the tables
    shape : Shape               the pair shape (a homogeneous team: the tube's)
    delta, reach, alpha_min : float
    work : Work, optional       scratch arrays (n, K) (``Rows.keep`` is then valid until their next use)
    cnt : ndarray (n,) int, optional   explicit columns of every row (``Store.cnt``; the columns past
                                them are pads): the compiled path sweeps those only
    compiled : bool, optional   take the compiled path (:mod:`~.kernels_pass`; default: its size rule
                                :func:`~.kernels_pass.use`); the same result either way
    order : kernels_pass.Order, optional   the compiled path's id order of the columns, kept from
                                step to step (``Step``)

    Returns
    -------
    Rows
    """
    R = np.asarray(R, float)
    cells = C.shape[0] * C.shape[1]
    if kernels_pass.use(cells) if compiled is None else compiled:        # one sweep, the same bits
        keep = np.empty(ts.shape, bool) if work is None else work.keep
        A, c, ages, off = kernels_pass.rows_select(
            t, R, C, ts, fz, uid, kernels_pass.full_counts(ts.shape) if cnt is None else cnt,
            float(delta), float(reach + delta), keep, order)
        if np.ndim(alpha_min) == 0 and R.ndim == 2 and len(R) == len(ts):      # the rows compiled too
            G, g, N, Q = kernels_pass.certify(shape, t, R, (C, sa, sb, su), A, c, ages, alpha_min, delta)
            return Rows(A, c, uid[A, c], ages, G, g, N, Q, keep, off)
    elif cells <= SMALL_CELLS and np.ndim(delta) == 0 and np.ndim(reach) == 0:    # entry by entry, Python floats
        return _rows_small(t, R, uid, C, ts, fz, sa, sb, su, shape, delta, reach, alpha_min, work)
    else:
        keep, a = near_mask(t, R, C, ts, fz, delta, reach, work)
        A, c = np.nonzero(keep)
        A, c = by_id(A, c, uid)                                    # the logical table's order
        ages, off = a[A, c], None
    G, g, N, Q = certify_rows(shape, R[A], C[A, c], ages, alpha_min, delta,
                              (sa[A, c], sb[A, c], su[A, c] >= t))
    return Rows(A, c, uid[A, c], ages, G, g, N, Q, keep, off)


#: a pass over at most this many table cells (n·K) that does not take the compiled path computes
#: entry by entry on Python floats (:func:`_rows_small`, :func:`_evidence_small`, :func:`_relay_small`):
#: the numpy code's IEEE operations in its order, without numpy's per-call overhead. Measured (CPU
#: µs for rows + evidence + relay on random tables of tests/test_small_passes.py, small / numpy, on
#: a loaded machine): n·K = 5 146 / 339, 25 353 / 532, 64 706 / 651, 100 960 / 580; the reference
#: mission (25 cells a step) and one agent's table (5) are below it, the grid at L = 10 (80) above
SMALL_CELLS = 32


def _ages_dtype(ts, fz, work):
    """The dtype of the ages the numpy passes compute (``work.a``'s, else ``ages_of``'s)."""
    return np.dtype(np.int64) if work is not None else np.result_type(ts.dtype, fz.dtype)


def _ages(t, tk, fk) -> list:
    """``ages_of`` of one table row (lists of ints): ``max(t − max(ts, fz), 0)``."""
    return [0 if a < 0 else a for a in [t - (x if x > y else y) for x, y in zip(tk, fk)]]


def _rows_small(t, R, uid, C, ts, fz, sa, sb, su, shape, delta, reach, alpha_min, work) -> Rows:
    """:func:`rows_pass`'s numpy path entry by entry on Python floats (the same bits): the ages, the
    near filter ``‖c − r‖ − δ a <= reach + δ``, the selection by id, :func:`~.separation.certify_list`."""
    n, K = ts.shape
    d = C.shape[2]
    Rl, Cl, tsl, fzl, uidl = R.tolist(), C.tolist(), ts.tolist(), fz.tolist(), uid.tolist()
    rhs = reach + delta
    delta = float(delta)
    sqrt = math.sqrt
    keep, A, cs, ids, ages, off, akl = [], [], [], [], [], [0], []
    for k in range(n):
        ak = _ages(t, tsl[k], fzl[k])
        akl.append(ak)
        if d == 2:                  # _dists written into the filter (the same operations, one sweep)
            r0, r1 = Rl[k]
            kk = [sqrt((c0 - r0) * (c0 - r0) + (c1 - r1) * (c1 - r1)) - delta * a <= rhs
                  for (c0, c1), a in zip(Cl[k], ak)]
        else:
            kk = [x - delta * a <= rhs for x, a in zip(_dists(Cl[k], Rl[k]), ak)]
        keep.append(kk)
        if True in kk:
            uk = uidl[k]
            sel = [(uk[j], j) for j in range(K) if kk[j]]
            if len(sel) > 1:
                sel.sort()                      # by id (a row's ids are distinct): the logical table's order
            for u, j in sel:
                A.append(k)
                cs.append(j)
                ids.append(u)
                ages.append(ak[j])
        off.append(len(A))
    sal = sbl = sul = None
    Nl: list = []
    if A:
        sal, sbl, sul = sa.tolist(), sb.tolist(), su.tolist()
        kj = list(zip(A, cs))
        sides = ([sal[k][j] for k, j in kj], [sbl[k][j] for k, j in kj], [sul[k][j] >= t for k, j in kj])
        Nl, Ql, gl = certify_list(shape, [Rl[k] for k in A], [Cl[k][j] for k, j in kj], ages, alpha_min,
                                  delta, sides)
        N = np.array(Nl, float)
        G, g, Q = -N, -np.array(gl, float), np.array(Ql, float)
    else:
        G, g, N, Q = np.zeros((0, d)), np.zeros(0), np.zeros((0, d)), np.zeros(0)
    rows = Rows(np.array(A, np.int64), np.array(cs, np.int64), np.array(ids, uid.dtype),
                np.array(ages, _ages_dtype(ts, fz, work)), G, g, N, Q, np.array(keep, bool).reshape(n, K),
                np.array(off, np.int64))
    rows._ol = off
    rows.small = True
    # the tables listed and every row's ages, for Step.after's small evidence and relay (the same
    # tables and t: the agents' steps between do not touch the Store; the numpy path reuses work.a so)
    rows._tl = [uidl, Cl, tsl, fzl, sal, sbl, sul, akl, (cs, Nl, ids, ages, keep)]
    return rows


# ------------------------------------------------------------------ the post-step passes
def evidence_pass(t: int, Rn, uid, C, ts, fz, sa, sb, su, rows: Rows, shape, delta: float, radius: float,
                  comm: float, work=None, cnt=None, far=None):
    """Every agent's certified next-step distance bounds (``Agent.last``'s ids, bound, ages; /safety):
    against the disks of its rows (direction n of the row, q recomputed from the table: the disk's
    or the side promise's when the row used its axis), and against every other known UAV within the
    evidence radius (Euclidean direction). Agent k's evidence depends only on its new reference
    ``Rn[k]``, its table and its own rows.

    Parameters
    ----------
    Rn : ndarray (n, d)      new references r(t)
    uid, C, ts, fz, sa, sb, su : the tables, as in :func:`rows_pass`
    rows : Rows              this step's rows of the same agents
    shape : Shape; delta : float (δ_j); radius : float (the others' tube radius); comm : float
    work : Work, optional    the scratch arrays of the :func:`rows_pass` of the same step (its ages
                             are reused: the same table, the same t)
    cnt : ndarray (n,) int, optional   explicit columns of every row (as in :func:`rows_pass`)
    far : tuple, optional    the evidence's far part, if already computed: the first five outputs of
                             :func:`~.kernels_pass.after_select` (with :func:`evidence_limit`, ``rows.off``)

    Returns
    -------
    ids, bound, ages : ndarray (E,)   grouped by agent: its rows' UAVs, then the far ones (table order)
    off : ndarray (n + 1,) int        agent k's evidence is ``off[k]:off[k+1]``
    agent : ndarray (E,) int          the agent of every entry
    """
    Rn = np.asarray(Rn, float)
    n, K = ts.shape
    compiled = far is None and kernels_pass.use(n * K)
    if far is None and not compiled and n * K <= SMALL_CELLS and np.ndim(delta) == 0:   # entry by entry
        tl = (uid.tolist(), C.tolist(), ts.tolist(), fz.tolist(), sa.tolist(), sb.tolist(), su.tolist())
        return _evidence_small(t, Rn.tolist(), tl, rows, shape, delta, evidence_limit(shape, radius, comm),
                               (uid.dtype, np.result_type(rows.ages.dtype, _ages_dtype(ts, fz, work))))[0]
    return _evidence_numpy(t, Rn, uid, C, ts, fz, sa, sb, su, rows, shape, delta, radius, comm, work, cnt, far,
                           compiled)


def _evidence_numpy(t, Rn, uid, C, ts, fz, sa, sb, su, rows, shape, delta, radius, comm, work, cnt, far, compiled):
    """:func:`evidence_pass`'s numpy code (the reference; ``far``: the compiled far part, or None;
    ``compiled``: compute it compiled)."""
    A, c, N = rows.A, rows.c, rows.N
    fc = A * ts.shape[1] + c                                    # the rows' flat cells
    Q = rowdot(N, np.take(C.reshape(-1, C.shape[2]), fc, axis=0)) + delta * rows.ages
    valid = np.take(su, fc) >= t
    if np.count_nonzero(valid):     # (none valid: np.where below would return Q's values)
        use = valid & np.all(isclose(N, -np.take(sa.reshape(-1, sa.shape[2]), fc, axis=0)), axis=1)
        Q = np.where(use, np.minimum(Q, -np.take(sb, fc)), Q)
    lim = evidence_limit(shape, radius, comm)
    n, K = ts.shape
    if compiled:
        far = kernels_pass.after_select(t, Rn, (uid, C, ts, fz, sa, sb, su), kernels_pass.full_counts(ts.shape)
                                        if cnt is None else cnt, rows.keep, rows.off, shape.hull_vertices,
                                        float(delta), lim, 0.0, 0, 0, True, False)[:5]
    if far is not None:             # the far part in place (agent k: its rows' slots, then its far cells)
        b = bounds(shape, Rn[A], N, Q)
        ids, bb, ag, AA, foff = far
        pr = np.arange(len(A)) + np.take(foff, A)
        ids[pr], bb[pr], ag[pr], AA[pr] = rows.ids, b, rows.ages, A
        return ids, bb, ag, rows.off + foff, AA
    if work is None:
        aa = ages_of(t, ts, fz)
        far = table_dist(C, Rn) <= lim + delta * aa
        far &= ~rows.keep
    else:
        # (the numpy rows pass left the ages in work.a; the small one did not: computed here)
        aa = ages_of(t, ts, fz, out=work.a) if rows.small else work.a
        dist = table_dist(C, Rn, work)
        rhs = np.multiply(aa, delta, out=work.f2)
        np.add(lim, rhs, out=rhs)
        far = np.less_equal(dist, rhs, out=work.far)
        far &= np.logical_not(rows.keep, out=work.b)
    Af, cf = np.nonzero(far)
    Af, cf = by_id(Af, cf, uid)                                # by id: the logical table's order
    fi = Af * K + cf                                            # flat cells (np.take: fast gathers)
    Cf, af = np.take(C.reshape(-1, C.shape[2]), fi, axis=0), np.take(aa, fi)
    Rf = np.take(Rn, Af, axis=0)
    D = Rf - Cf
    E = D / np.maximum(rownorm(D), 1e-12)[:, None]
    AA = np.concatenate([A, Af])
    # the rows' bounds and the far ones in one call (row by row: the same bits as two calls)
    bb = bounds(shape, np.take(Rn, AA, axis=0), np.concatenate([N, E]),
                np.concatenate([Q, rowdot(E, Cf) + delta * af]))
    ids, ag = np.concatenate([rows.ids, np.take(uid, fi)]), np.concatenate([rows.ages, af])
    if n == 1:                      # one agent (Agent._evidence): already in order, rows first, then far
        return ids, bb, ag, np.array([0, len(AA)]), AA
    o = np.argsort(AA, kind="stable")                           # by agent: rows first, then far
    return ids[o], bb[o], ag[o], offsets(np.bincount(AA, minlength=n)), AA[o]


def _evidence_small(t, Rl, tl, rows: Rows, shape, delta, lim, dtypes, akl=None, rl=None):
    """:func:`evidence_pass`'s numpy path entry by entry on Python floats (the same bits), on the
    tables as lists ``tl`` (uid, C, ts, fz, sa, sb, su) and the new references ``Rl`` (n,) of d floats;
    ``dtypes``: the ids' and ages' dtypes of the numpy path; ``akl`` (n,) lists (K,), optional: every
    row's ages ``_ages(t, ts[k], fz[k])`` if known (``_rows_small``'s, the same t and tables); ``rl``,
    optional: ``rows``' columns, directions, ids, ages and near filter as lists, if known (``_rows_small``'s).

    Returns
    -------
    (ids, bound, ages, off, agent) : evidence_pass's result
    dist : list (n,) of lists (K,)   ``table_dist(C, Rn)`` (the relay's distances)
    """
    uidl, Cl, tsl, fzl, sal, sbl, sul = tl
    V = _lists(shape)[0]
    delta = float(delta)
    if rl is None:
        cs, Nl, rid, rag, keep = rows.c.tolist(), rows.N.tolist(), rows.ids.tolist(), rows.ages.tolist(), \
            rows.keep.tolist()
    else:
        cs, Nl, rid, rag, keep = rl
    ol = rows._ol if rows._ol is not None else rows.off.tolist()
    ids, bb, ag, AA, off, dist = [], [], [], [], [0], []
    d = len(Rl[0]) if Rl else 0
    dot = DOTS.get(d, _dot)
    for k in range(len(keep)):
        r, row = Rl[k], Cl[k]
        for e in range(ol[k], ol[k + 1]):           # its rows' UAVs: the row's direction
            j, nn = cs[e], Nl[e]
            q = dot(nn, row[j]) + delta * rag[e]
            if sul[k][j] >= t:
                s = sal[k][j]
                if all(abs(nn[i] - -s[i]) <= 1e-8 + 1e-5 * abs(-s[i]) for i in range(d)):     # isclose(n, −s)
                    m = -sbl[k][j]
                    q = q if q < m else m            # np.minimum(q, m) (on a tie numpy returns m)
            ids.append(rid[e])
            bb.append(dot(nn, r) - q - _width(V, nn))
            ag.append(rag[e])
            AA.append(k)
        dk = _dists(row, r)
        dist.append(dk)
        ak = _ages(t, tsl[k], fzl[k]) if akl is None else akl[k]
        kk, uk = keep[k], uidl[k]
        sel = [(uk[j], j) for j in range(len(dk)) if not kk[j] and dk[j] <= lim + delta * ak[j]]
        if len(sel) > 1:
            sel.sort()                               # by id (distinct in a row): the logical table's order
        if sel:                                      # the far ones: the Euclidean direction
            bb += _far_bounds(sel, row, r, dk, ak, V, delta)
            ids += [u for u, _ in sel]
            ag += [ak[j] for _, j in sel]
            AA += [k] * len(sel)
        off.append(len(AA))
    return (np.array(ids, dtypes[0]), np.array(bb, float), np.array(ag, dtypes[1]), np.array(off, np.int64),
            np.array(AA, np.int64)), dist


def _far_bounds(sel, row, r, dk, ak, V, delta) -> list:
    """The far evidence's bounds of the cells ``j`` of ``sel`` ((id, j) pairs) of one table row:
    ``E·r − (E·c + δ a) − σ(E)``, ``E = (r − c) / max(‖r − c‖, 1e-12)`` (``dk[j]``: ‖c − r‖, the same
    bits), on Python floats (written out for d = 2 and 3: the same operations in the same order)."""
    out = []
    if len(r) == 2 and len(V) == 4:     # (four vertices: max and min written out, the same comparisons)
        r0, r1 = r
        (a0, a1), (b0, b1), (g0, g1), (h0, h1) = V
        for _, j in sel:
            c0, c1 = row[j]
            x = dk[j]
            if not x > 1e-12:
                x = 1e-12
            e0, e1 = (r0 - c0) / x, (r1 - c1) / x
            p0, p1, p2, p3 = e0 * a0 + e1 * a1, e0 * b0 + e1 * b1, e0 * g0 + e1 * g1, e0 * h0 + e1 * h1
            hi = p0
            if p1 > hi:
                hi = p1
            if p2 > hi:
                hi = p2
            if p3 > hi:
                hi = p3
            lo = p0
            if p1 < lo:
                lo = p1
            if p2 < lo:
                lo = p2
            if p3 < lo:
                lo = p3
            w = hi - lo
            if not w > 0.0:
                w = _width(V, (e0, e1))
            out.append(e0 * r0 + e1 * r1 - (e0 * c0 + e1 * c1 + delta * ak[j]) - w)
        return out
    if len(r) == 2:
        r0, r1 = r
        for _, j in sel:
            c0, c1 = row[j]
            x = dk[j]
            if not x > 1e-12:
                x = 1e-12                            # (max(‖D‖, 1e-12))
            e0, e1 = (r0 - c0) / x, (r1 - c1) / x
            P = [e0 * v0 + e1 * v1 for v0, v1 in V]
            w = max(P) - min(P)
            if not w > 0.0:
                w = _width(V, (e0, e1))
            out.append(e0 * r0 + e1 * r1 - (e0 * c0 + e1 * c1 + delta * ak[j]) - w)
        return out
    d = len(r)
    dot = DOTS.get(d, _dot)
    for _, j in sel:
        c = row[j]
        x = dk[j]
        if not x > 1e-12:
            x = 1e-12
        E = [(r[i] - c[i]) / x for i in range(d)]
        out.append(dot(E, r) - (dot(E, c) + delta * ak[j]) - _width(V, E))
    return out


def _relay_small(t, uidl, tsl, dist, radius, max_age, own, rmax, tab):
    """:func:`relay_pass` (:func:`~.knowledge.relay_select` and :func:`~.knowledge.pack_relays`) on
    Python values (the same bits): the selection entry by entry on the ids ``uidl`` and steps ``tsl``
    as lists (n,) of lists (K,) and the distances ``dist`` (n,) of lists (K,) (``table_dist(C, Rn)``),
    ``own`` (n,) ints or None; the packing one gather of the tables ``tab`` (uid, C, ts, fz, sa, sb, su)
    (pack_relays' row: uid, ts, fz, su, c, side axis, side b; the integers' conversion to float64 is
    exact or rounded to nearest either way). Returns ``(M (k, 5 + 2d), off (n + 1,))``."""
    uid, C, ts, fz, sa, sb, su = tab
    K = ts.shape[1]
    fl, off = [], [0]
    for k, cols in enumerate(_relay_cols(t, dist, tsl, uidl, radius, max(t - max_age, 0), own, rmax)):
        b = k * K
        fl += [b + j for j in cols]
        off.append(len(fl))
    P = np.concatenate([uid[..., None], ts[..., None], fz[..., None], su[..., None], C, sa, sb[..., None]], axis=2,
                       dtype=float)
    return P.reshape(-1, P.shape[2])[fl], np.array(off, np.int64)


def offsets(counts) -> np.ndarray:
    """``[0, cumsum(counts)...]`` (n + 1,) int64 of per-group counts (n,): group k is
    ``off[k]:off[k+1]``."""
    off = np.zeros(len(counts) + 1, np.int64)
    np.cumsum(counts, out=off[1:])
    return off


def evidence_limit(shape, radius: float, comm: float) -> float:
    """The evidence radius without the disk: ``comm + (own tube radius + the others') + 1``."""
    return comm + (shape.radius + radius) + 1.0


def relay_pass(t: int, Rn, uid, C, ts, fz, sa, sb, su, radius: float, max_age: int, work=None, dist=None,
               own=None, rmax: int = RELAY_MAX):
    """Every agent's relay block (``Knowledge.relay``: :func:`~.knowledge.relay_select` and
    :func:`~.knowledge.pack_relays` on its own table and new reference): (k, 5 + 2d) packed
    entries grouped by agent, and offsets (n + 1,). ``dist``: ``table_dist(C, Rn)`` if known;
    ``own`` (n,): the agents' own ids (the relay window's stagger); ``rmax``: entries per message at most.
    (The compiled path: :func:`~.kernels_pass.after_select`, from ``Step.after``.)"""
    compiled = kernels_pass.use(ts.size)
    if not compiled and ts.size <= SMALL_CELLS:                 # entry by entry, Python values
        Rl = np.asarray(Rn, float).tolist()
        dl = [_dists(row, r) for row, r in zip(C.tolist(), Rl)] if dist is None else dist.tolist()
        ol = None if own is None else np.asarray(own, np.int64).tolist()
        return _relay_small(t, uid.tolist(), ts.tolist(), dl, radius, max_age, ol, rmax, (uid, C, ts, fz, sa, sb, su))
    A, c, cnt = relay_select(t, Rn, C, ts, radius, max_age, work, dist, uid, counts=True, own=own, rmax=rmax,
                             compiled=compiled)
    M = pack_relays(uid, C, ts, fz, sa, sb, su, A, c)
    return M, offsets(cnt)


class Step:
    """The batched passes of one step for a homogeneous team, around the agents' own steps.

    ``before`` computes every agent's rows (after the inbox merge); the simulator hands agent k its
    ``rows.of(k)`` through ``Agent.step(..., batch=...)``; the agent then leaves its evidence and
    its message's relay block to ``after``, which computes both for all agents in one pass each
    and fills them in (``Agent.last``; the ``Relay`` of the message, before it is sent).

    Parameters
    ----------
    store : Store      the team's tables (agent k: row k)
    team : Team        homogeneous
    """

    def __init__(self, store, team):
        self.s, self.T = store, team
        self.rows: Rows | None = None
        self.evidence: tuple | None = None
        self.need = Need.of(team)           # how far from r(t−1) the step's filters reach (homogeneous)
        self._all = np.arange(store.n)
        self._compiled = False
        self._small = False
        self._ownl: tuple | None = None     # (the own ids, as a list)
        self.order = kernels_pass.Order()   # the compiled passes' id order of every row's columns
        self._own: np.ndarray | None = None  # the agents' own ids, by row (Step.after)
        if kernels_pass.use(store.n * store.K):         # load the kernels in the set-up, not in step 0
            kernels_pass.warm(self._tab(), store.cnt, team.shape.hull_vertices)
        self.work = self._work(store.shape)

    def _work(self, shape) -> Work:
        """Scratch arrays for tables of ``shape``: the compiled passes' ``keep`` only once numba is
        loaded (the rule then stays compiled), else all the numpy passes' (made now: the set-up)."""
        return Work(shape, only=("keep",) if kernels.path() == "numba" else None)

    def _tab(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        s = self.s
        return s.col_ids, s.C, s.ts, s.fz, s.sa, s.sb, s.su

    def before(self, t: int, R) -> Rows:
        """Rows of every agent at step t; ``R`` (L, d): the agents' references r(t−1)."""
        T, s = self.T, self.s
        # docs §7.3, "compact tables": every implicit UAV that a filter of this step can select (the
        # rows' here, the evidence's and relay's after the step) is made explicit first
        s.materialise(self._all, R, self.need.before(t))
        if self.work.shape != s.shape:
            self.work = self._work(s.shape)
        # the compiled path or numpy for this step's three passes (decided once: numpy's evidence
        # reuses the ages the numpy rows pass left in the scratch arrays)
        self._compiled = kernels_pass.use(s.n * s.K)
        self._small = not self._compiled and s.n * s.K <= SMALL_CELLS    # (rows_pass's own rule too)
        self.rows = rows_pass(t, R, *self._tab(), T.shape, T.delta, T.reach, T.alpha_min, self.work, s.cnt,
                              compiled=self._compiled, order=self.order)
        return self.rows

    def after(self, t: int, agents, out, Rn=None) -> None:
        """Evidence and relay blocks of every agent, from its new reference (``agents[k].r``;
        ``Rn`` (L, d): those references, if known)."""
        T, rows = self.T, self.rows
        if rows is None:
            raise RuntimeError("batch.Step.after before before")
        Rn = np.array([a.r for a in agents], float) if Rn is None else Rn
        if not self.s.covers_all(self._all, Rn, self.need.after(t)):        # the motion bound (M) broken
            raise RuntimeError(f"step {t}: a reference r(t) left the ball its knowledge table was made explicit "
                               "in around r(t−1) (a move beyond the motion bound δ)")
        s = self.s
        own = self._own
        if own is None or len(own) != len(agents):      # the agents' own ids (the relay window's stagger)
            own = self._own = np.fromiter((a.id for a in agents), np.int64, len(agents))
        if self._compiled:                       # the far and relay filters in one compiled sweep
            *far, _, roff, M = kernels_pass.after_select(
                t, Rn, self._tab(), s.cnt, rows.keep, rows.off, T.shape.hull_vertices, float(T.delta),
                evidence_limit(T.shape, T.shape.radius, T.comm), float(T.relay_radius),
                max(t - T.relay_age, 0), int(T.relay_max), True, True, self.order, own)
            ids, b, ag, off, A = evidence_pass(t, Rn, *self._tab(), rows, T.shape, T.delta, T.shape.radius,
                                               T.comm, far=far)
        elif self._small:                        # entry by entry on Python floats, the tables listed once
            kernels_pass.use(s.n * s.K)          # (the size rule's count of the numpy path's two calls)
            kernels_pass.use(s.n * s.K)
            tab = self._tab()
            # the tables as the rows pass listed them, and its ages (the same tables and t), else listed now
            tl = tuple(x.tolist() for x in tab) + (None, None) if rows._tl is None else rows._tl
            (ids, b, ag, off, A), dist = _evidence_small(
                t, np.asarray(Rn, float).tolist(), tl[:7], rows, T.shape, T.delta,
                evidence_limit(T.shape, T.shape.radius, T.comm), (tab[0].dtype, rows.ages.dtype), *tl[7:])
            if self._ownl is None or self._ownl[0] is not own:
                self._ownl = (own, own.tolist())
            M, roff = _relay_small(t, tl[0], tl[2], dist, T.relay_radius, T.relay_age, self._ownl[1], T.relay_max,
                                   tab)
        else:
            ids, b, ag, off, A = evidence_pass(t, Rn, *self._tab(), rows, T.shape, T.delta, T.shape.radius,
                                               T.comm, self.work)
            # the evidence pass left table_dist(C, Rn) in work.f1: the relay's distances, the same bits
            M, roff = relay_pass(t, Rn, *self._tab(), T.relay_radius, T.relay_age, self.work, self.work.f1, own,
                                 T.relay_max)
        self.evidence = (A, ids, b, ag)                 # for Evidence.step (one array per field)
        o, ro = off.tolist(), roff.tolist()
        for a, m, i, j, ri, rj in zip(agents, out, o, o[1:], ro, ro[1:]):
            last = a.last                        # (as last.update(ids=..., bound=..., ages=...))
            last["ids"], last["bound"], last["ages"] = ids[i:j], b[i:j], ag[i:j]
            m.relay.M = M[ri:rj]
        pack_blocks(out, M, roff)       # every message's packed entries for the merge, in one array
