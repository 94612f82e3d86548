"""The inbox merge and the tables' growth made cheaper (issue 9, round 12) against the code they
replace, bit for bit.

:func:`~.kernels_merge.merge_small` now tests each delivery's latest message in the same loop as its
entries and writes the winners with ``ndarray.put``; ``_merge_small_old`` below is the function it
replaces (session 10), kept as the oracle. Both run on two copies of the same Stores and
deliveries — 2-D and 3-D, relayed entries of tied steps, late and repeated deliveries (a cell's
latest message: the first of its latest step), deliveries in a random order, side promises, event
logs, a step mirror lowered below the table's steps, Stores that still make cells explicit (steps
declined part-way through the loop: nothing may be written) and entries about a UAV without a
team row — and every Store array, the events learned and the answer must be the same.

:meth:`~.knowledge.Store.materialise` asks the k-d tree for unsorted hits (``Store.insert`` sorts
every row's new cells by id itself); ``_materialise_old`` (sorted hits) is the oracle, on random
rows, points and radii (scalar and per row, balls from a few UAVs to the whole team, rows already
partly explicit, the Store growing, rows that become full), through both of ``Store.insert``'s paths.
"""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from test_merge_fast5 import _small_step, _snapshot, _unchanged
from test_merge_kernel import _messages

from conftest import store_differ, store_team
from setsynth.runtime import kernels, kernels_merge, knowledge
from setsynth.runtime.batch import merge_inboxes
from setsynth.runtime.kernels_merge import SMALL_CELLS, SMALL_ENTRIES
from setsynth.runtime.knowledge import SLACK, Store, _finite, _widen


def _merge_small_old(store, knows, R, S, TS, messages) -> bool:
    """``kernels_merge.merge_small`` as of session 10 (ebf4124), verbatim: the oracle."""
    n, L1 = store.pos.shape
    if n * L1 > SMALL_CELLS or len(store.row_of_uid) > 64 * SMALL_CELLS:    # (the uid lookup: a list)
        return False
    msgs = messages.tolist()
    blocks = [m._block for m in msgs]
    Bd = np.concatenate(blocks)
    if len(Bd) > SMALL_ENTRIES:
        return False
    rou = store.row_list()
    nu = len(rou)
    ut = Bd[:, :2].astype(np.int64).tolist()    # every entry's uid and step (integers, exact in float64)
    Rl, Sl, TSl = R.tolist(), S.tolist(), TS.tolist()
    pos, tsm, ts = store.pos.tolist(), store.tsm.tolist(), store.ts.tolist()
    win: dict = {}                          # (receiver row, column) -> (row of Bd, team row): the last win
    j = 0
    for i, blk in enumerate(blocks):        # the deliveries in merge order, each message's entries in order
        r = Rl[i]
        pr, mr, tr = pos[r], tsm[r], ts[r]
        if pr[Sl[i]] < 0:
            return False                    # (an implicit sender: made explicit on the numpy path)
        j1 = j + len(blk)
        for q, (uid, t) in enumerate(ut[j:j1], j):
            u = rou[uid] if 0 <= uid < nu else -1
            if u < 0:
                return False                # (an entry about a UAV without a team row)
            if t > mr[u]:
                c = pr[u]
                if c < 0:
                    return False            # (a live entry about an implicit UAV)
                if t > tr[c]:
                    tr[c] = t
                    mr[u] = t
                    win[r, c] = (q, u)
        j = j1
    if win:
        K, d = store.K, store.d
        fl, e, fm, tv = [], [], [], []      # flat cells of the (n, K) tables, rows of Bd, map cells, steps
        for (r, c), (k, u) in win.items():
            fl.append(r * K + c)
            e.append(k)
            fm.append(r * L1 + u)
            tv.append(ts[r][c])
        b = Bd[e]
        fc = np.array(fl, np.int64)
        store.C.reshape(-1, d)[fc] = b[:, 4:4 + d]
        store.ts.reshape(-1)[fc] = tv
        store.fz.reshape(-1)[fc] = b[:, 2]
        store.sa.reshape(-1, d)[fc] = b[:, 4 + d:4 + 2 * d]
        store.sb.reshape(-1)[fc] = b[:, -1]
        store.su.reshape(-1)[fc] = b[:, 3]
        store.tsm.reshape(-1)[fm] = tv
    # the latest message of every sender (the first of its latest step) and the events not applied yet
    lt, sn = store.lt.tolist(), store.sn.tolist()
    late: dict = {}                         # (receiver row, column) -> the delivery: the latest
    new = []
    for i, m in enumerate(msgs):
        r = Rl[i]
        c = pos[r][Sl[i]]
        t = TSl[i]
        if t > lt[r][c]:
            lt[r][c] = t
            late[r, c] = i
        if len(m.events) > sn[r][c]:
            new.append(i)
    if late:
        K = store.K
        lc = np.array([r * K + c for r, c in late], np.int64)
        store.lt.reshape(-1)[lc] = [TSl[i] for i in late.values()]
        store.lm.reshape(-1)[lc] = messages if len(late) == len(msgs) else messages[list(late.values())]
    for i in new:
        knows[Rl[i]].merge_events(msgs[i])
    return True


def _events(team):
    return [(k.detected, k.aggregated, k.exited, k.log) for k in team]


def _fly(d, seed, L, steps, full, p, shuffled=False):
    """The old and the new merge_small on copies of the same Stores and deliveries, every step
    compared (a declined step: both decline, neither writes, and the numpy path merges it in both).
    Returns (steps merged, steps declined)."""
    rng = np.random.default_rng([12, d, seed, L])
    ids = sorted(rng.choice(np.arange(1, 40), L, replace=False).tolist())
    starts = {u: rng.uniform(-50, 50, d) for u in ids}
    (so, to), (sn, tn) = store_team(ids, starts), store_team(ids, starts)
    if full:
        a, u = np.divmod(np.arange(L * L), L)
        for st in (so, sn):
            st.insert(a[a != u], u[a != u], compiled=False)
    sent, merged, declined = {}, 0, 0
    for t in range(steps):
        # (a second, different message of the same sender and step: ties of ``lt``, the first wins)
        sent[t], sent[t, 1] = (_messages(rng, t, ids, d, packed=t % 2 == 0) for _ in range(2))
        q = p[0] + (p[1] - p[0]) * rng.random()
        due = [(r, s, ts, int(rng.random() < 0.1)) for ts in range(max(0, t - 3), t) for s in range(L)
               for r in range(L) if r != s and rng.random() < q]
        if due:                                  # the same message delivered twice to a receiver
            due += [due[i] for i in rng.integers(0, len(due), 3)]
            due += [(r, s, ts, 1 - v) for r, s, ts, v in due[:2]]
        due.sort()
        if shuffled:                             # (any order: the merge order is the deliveries')
            due = [due[i] for i in rng.permutation(len(due))]
        if not due:
            continue
        if t % 3 == 2:                           # the step mirror is only a lower bound: lowered in places
            a, u = rng.integers(0, L, 10), rng.integers(0, L, 10)
            ok = (a != u) & (so.pos[a, u] >= 0)
            for st in (so, sn):
                st.tsm[a[ok], u[ok]] = -1
        M = np.empty(len(due), object)
        M[:] = [sent[(ts, 1) if v else ts][s] for _, s, ts, v in due]
        x = tuple(np.array([e[i] for e in due], np.int64) for i in range(3)) + (M,)
        snap = _snapshot(sn)
        a_old = _merge_small_old(so, to, *x)
        a_new = kernels_merge.merge_small(sn, tn, *x)
        assert a_old == a_new, t
        if a_new:
            merged += 1
        else:
            declined += 1
            assert _unchanged(sn, snap), t
            for st, tm in ((so, to), (sn, tn)):
                merge_inboxes(st, tm, *x, compiled=False)
        assert store_differ(so, sn) == [], t
        assert _events(to) == _events(tn), t
    return merged, declined


@pytest.mark.parametrize("d, seed, shuffled", [(2, 0, False), (2, 1, True), (3, 2, False)])
def test_merge_small_full_tables(d, seed, shuffled):
    """Every cell explicit: most steps merged (declined for their size only), the same Store."""
    merged, declined = _fly(d, seed, L=6, steps=40, full=True, p=(0.1, 0.5), shuffled=shuffled)
    assert merged >= 25


@pytest.mark.parametrize("d, seed", [(2, 3), (3, 4)])
def test_merge_small_declines_part_way(d, seed):
    """Tables that still make cells explicit: steps declined (after some deliveries' latest
    messages were tested: nothing written) and steps merged, the same Store throughout."""
    merged, declined = _fly(d, seed, L=12, steps=40, full=False, p=(0.03, 0.12))
    assert merged >= 5 and declined >= 5


def test_merge_small_foreign_uid_in_the_last_delivery():
    """An entry about a UAV without a team row in the last delivery (every earlier delivery's
    latest message already tested): declined, nothing written; and the step without it: merged,
    the oracle's Store."""
    store, team, x = _small_step(foreign=True)
    R, S, TS, M = x
    k = int(np.flatnonzero(S == 0)[-1])          # (message 0 carries the foreign entry: put it last)
    o = np.r_[np.delete(np.arange(len(R)), k), k]
    x = (R[o], S[o], TS[o], M[o])
    snap = _snapshot(store)
    assert not kernels_merge.merge_small(store, team, *x) and _unchanged(store, snap)
    (s1, t1, y), (s2, t2, _) = _small_step(), _small_step()
    assert _merge_small_old(s1, t1, *y) and kernels_merge.merge_small(s2, t2, *y)
    assert store_differ(s1, s2) == [] and _events(t1) == _events(t2)


def _materialise_old(self, rows, p, need) -> int:
    """``Store.materialise`` as of session 10 (ebf4124), verbatim but for ``self``: the oracle."""
    rows = np.asarray(rows, np.int64)
    p = np.asarray(p, float).reshape(len(rows), self.d)
    if self._full and _finite(p, need):     # (covers: every row's ball is everything)
        return 0
    need = np.broadcast_to(np.asarray(need, float), rows.shape)
    todo = np.flatnonzero(~self.covers(rows, p, need))
    if not len(todo):
        return 0
    full = self.cnt[rows[todo]] >= self.L - (self.owner[rows[todo]] >= 0)     # every other UAV explicit
    if full.any():                  # (the tree's answer would make nothing explicit: its ball, the plane)
        r = rows[todo[full]]
        self.mc[r], self.mr[r] = p[todo[full]], np.inf
        todo = todo[~full]
        self._full = bool(np.all(self.mr == np.inf)) and bool(np.isfinite(self.mc).all())
        if not len(todo):
            return 0
    r, q = rows[todo], p[todo]
    rad = _widen(need[todo]) + SLACK
    hits = self._sh.tree().query_ball_point(q, rad, return_sorted=True)     # by team row: by id
    lens = np.fromiter((len(h) for h in hits), np.int64, len(hits))
    u = np.fromiter(itertools.chain.from_iterable(hits), np.int64, int(lens.sum()))
    a = np.repeat(r, lens)
    keep = u != self.owner[a]
    self.insert(a[keep], u[keep])
    self.mc[r], self.mr[r] = q, rad
    full = self.cnt[r] >= self.L - (self.owner[r] >= 0)         # every other UAV explicit
    self.mr[r[full]] = np.inf
    # (Knowledge.attach only raises a row's radius: it never undoes this)
    self._full = bool(np.all(self.mr == np.inf)) and bool(np.isfinite(self.mc).all())
    self.requeries += len(todo)
    return len(todo)


@pytest.mark.parametrize("d, seed, compiled", [(2, 0, False), (3, 1, False), (2, 2, True), (3, 3, True)])
def test_materialise_unsorted_hits(monkeypatch, d, seed, compiled):
    """The same Store after every call (and the same count of rows that asked the tree), with the
    rows' hits in the tree's own order: the cells each row makes explicit, and their columns, do
    not depend on it. ``compiled``: Store.insert's compiled passes (numba), else its numpy code."""
    if compiled:
        if not kernels.enabled():
            pytest.skip("numba not installed (extra 'fast') or SETSYNTH_JIT=0")
        kernels_merge.message_index(np.zeros(1, np.int64), np.zeros(1, np.int64), 1)   # (a kernel ran)
        monkeypatch.setattr(knowledge, "INSERT_COMPILED", 1)
    else:
        monkeypatch.setattr(knowledge, "INSERT_COMPILED", 1 << 40)
    rng = np.random.default_rng([12, d, seed])
    L = 150
    ids = np.sort(rng.choice(np.arange(1, 4 * L), L, replace=False))
    P = rng.uniform(-60, 60, (L, d))
    so, sn = Store(ids, P), Store(ids, P)
    unsorted = 0
    for t in range(30):
        rows = np.sort(rng.choice(L, int(rng.integers(1, L + 1)), replace=False))
        p = P[rows] + rng.normal(0, 3 * (t % 4), (len(rows), d))
        need = float(rng.uniform(0, 40)) if t % 2 else rng.uniform(0, 25 + 5 * t, len(rows))
        if t == 25:
            need = 1e3                       # (every UAV within the ball: rows become full)
        if t % 5 == 4:                       # rows partly explicit already (a merge's insertions)
            a, u = rng.integers(0, L, 200), rng.integers(0, L, 200)
            for st in (so, sn):
                st.insert(a[a != u], u[a != u])
        q = sn._sh.tree().query_ball_point(p, _widen(np.broadcast_to(need, rows.shape)) + SLACK, return_sorted=False)
        unsorted += sum(list(h) != sorted(h) for h in q)
        assert _materialise_old(so, rows, p, need) == sn.materialise(rows, p, need), t
        assert store_differ(so, sn) == [] and so.requeries == sn.requeries, t
    assert unsorted > 50                     # (the tree's order differs from the ids' order)
    assert so.K == L and so._full is False and (so.mr == np.inf).any() and so.cnt.min() > 0
