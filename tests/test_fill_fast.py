"""Filling the knowledge tables cheaper (issue 9): the compiled insertion and the one-pass merge
against the code paths they replace, bit for bit.

* ``Store.insert(compiled=True)`` (:func:`~.kernels_merge.insert_mark`, :func:`~.kernels_merge.insert_write`)
  against its numpy passes (``compiled=False``, the reference): random cells with repeats, cells
  already explicit, growths (from 8 columns to L), a one-row Store (``Knowledge``'s own);
* :func:`~.kernels_merge.scan_fill` (the scan, the insertion and the deferred merge in one pass)
  against :func:`~.kernels_merge.scan`, the numpy ``Store.insert`` and :func:`~.kernels_merge.apply`
  on random packed messages (relayed entries about implicit UAVs, about the receiver, about no
  team member, with step −1, tied steps; implicit senders; a step mirror lowered below the steps),
  with rows that fit their capacity and rows that do not in the same merge; and what the other
  passes rely on: an explicit cell changes only when its step strictly rises (or it is appended).
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import store_differ
from setsynth.runtime import kernels, kernels_merge
from setsynth.runtime.knowledge import Store

needs_numba = pytest.mark.skipif(not kernels.enabled(), reason="numba not installed (extra 'fast') or SETSYNTH_JIT=0")





def _pair(L, d, rng, owners=None):
    ids = np.sort(rng.choice(np.arange(1, 5 * L + 2), L, replace=False))
    P = rng.uniform(-50, 50, (L, d))
    return Store(ids, P, owners=owners), Store(ids, P, owners=owners)


@needs_numba
@pytest.mark.parametrize("L, d, seed", [(40, 2, 0), (40, 3, 1), (7, 2, 2), (200, 2, 3)])
def test_compiled_insert_gives_the_numpy_store(L, d, seed):
    """Every array of the two Stores equal after every insertion (K too), no mark left in ``pos``;
    the insertions grow the Store several times, up to L columns."""
    rng = np.random.default_rng(seed)
    sn, sc = _pair(L, d, rng)
    grew = 0
    for step in range(30):
        m = int(rng.integers(0, 4 * L))
        a = rng.integers(0, L, m)
        u = rng.integers(0, L, m)
        if m and rng.random() < 0.3:                   # repeats within one insertion
            a, u = np.concatenate([a, a[:m // 2]]), np.concatenate([u, u[:m // 2]])
        keep = a != u                                  # (never a row's owner)
        a, u = a[keep], u[keep]
        if len(a):                                     # cells with content, as a merge leaves them
            for s in (sn, sc):
                s.insert(a[:1], u[:1], compiled=False)
                c = s.pos[a[0], u[0]]
                s.ts[a[0], c], s.C[a[0], c, 0], s.su[a[0], c] = step, 1.5 * step, step + 2
        k0 = sc.K
        sn.insert(a, u, compiled=False)
        sc.insert(a, u, compiled=True)
        grew += sc.K > k0
        assert store_differ(sn, sc) == [], step
        assert (sc.pos >= -1).all()
    assert sc.K == L and (grew >= 2 or L <= 8)


@needs_numba
def test_compiled_insert_of_a_one_row_store_and_the_size_rule():
    """A ``Knowledge``-like one-row Store (its owner a team row, no owner column): the same as numpy;
    the default takes the compiled passes only once a kernel ran and for INSERT_COMPILED cells or
    more, and never for rows out of range (numpy's own error then)."""
    rng = np.random.default_rng(7)
    sn, sc = _pair(50, 2, rng, owners=[3])
    for k in range(7):
        u = rng.integers(0, 50, 30) if k < 6 else np.arange(50)
        u = u[u != 3]
        sn.insert(np.zeros(len(u), int), u, compiled=False)
        sc.insert(np.zeros(len(u), int), u, compiled=True)
        assert store_differ(sn, sc) == []
    assert sorted(sc.cu[0, :sc.cnt[0]].tolist()) == sorted(set(range(50)) - {3}) and sc.K == 50
    kernels_merge.insert_mark(np.zeros(1, np.int64), np.zeros(1, np.int64), np.full((1, 2), 0, np.int32), 1)
    calls = []
    real = kernels_merge.insert_mark
    try:
        kernels_merge.insert_mark = lambda *a: (calls.append(len(a[0])), real(*a))[1]
        s, _ = _pair(50, 2, rng)
        s.insert(np.arange(3), np.arange(3) + 1)                             # few: numpy
        s.insert(np.arange(40), (np.arange(40) + 5) % 50)                  # many: compiled
        with pytest.raises(IndexError):
            s.insert(np.full(20, 1), np.full(20, 50))                      # out of range: numpy's error
    finally:
        kernels_merge.insert_mark = real
    assert calls == [40]


def _step(rng, t, L, d, ids, late=3, foreign=True):
    """Random packed messages sent at steps t−late..t−1 and their deliveries at t, sorted by
    (receiver, sender, step): R, S, TS, and the scan's inv, boff, B."""
    sent, blocks = {}, []
    for ts in range(max(0, t - late), t):
        for s in range(L):
            if rng.random() < 0.5:
                continue
            k = int(rng.integers(0, 9))
            rows = np.zeros((k + 1, 5 + 2 * d))
            who = rng.choice(len(ids) + 3 * foreign, k)      # (past the team: uids without a row)
            rows[0, 0], rows[0, 1] = ids[s], ts           # own entry first
            rows[1:, 0] = np.where(who < len(ids), ids[np.minimum(who, len(ids) - 1)], 10 ** 6 + who)
            rows[1:, 1] = rng.integers(max(-1, ts - 3), ts + 1, k)     # (narrow: tied steps; −1 never wins)
            rows[:, 2] = rng.integers(-1, ts + 3, k + 1)
            rows[:, 3] = rng.integers(-1, ts + 3, k + 1)
            rows[:, 4:] = rng.normal(size=(k + 1, 1 + 2 * d))
            sent[s, ts] = len(blocks)
            blocks.append(rows)
    p = 0.05 + 0.3 * rng.random()
    due = sorted((r, s, ts) for (s, ts) in sent for r in range(L) if r != s and rng.random() < p)
    if not due:
        return None
    R, S, TS = (np.array([x[i] for x in due], np.int64) for i in range(3))
    inv = np.array([sent[s, ts] for _, s, ts in due], np.int64)
    boff = np.concatenate([[0], np.cumsum([len(b) for b in blocks])]).astype(np.int64)
    return R, S, TS, inv, boff, np.concatenate(blocks)


def _old(s, R, S, inv, boff, B):
    """The merge's former passes: scan, the numpy insertion, apply."""
    D, ins = kernels_merge.scan(R, S, inv, boff, B, s.row_of_uid, s.pos, s.tsm, s.C, s.ts, s.fz, s.sa, s.sb, s.su)
    if len(ins):
        s.insert(ins[:, 0], ins[:, 1], compiled=False)
    if len(D):
        kernels_merge.apply(D, B, s.pos, s.C, s.ts, s.fz, s.sa, s.sb, s.su, s.tsm)


def _new(s, R, S, inv, boff, B, compiled_insert):
    D, ins = kernels_merge.scan_fill(R, S, inv, boff, B, s.row_of_uid, s.pos, s.tsm, s.C, s.ts, s.fz, s.sa, s.sb,
                                     s.su, s.cu, s.col_ids, s.cnt, s.ids, s.P)
    assert (s.pos >= -1).all()                                   # no mark left
    if len(ins):
        assert len(np.unique(ins[:, 0] * (s.L + 1) + ins[:, 1])) == len(ins)
        s.insert(ins[:, 0], ins[:, 1], compiled=compiled_insert)
    if len(D):
        kernels_merge.apply(D, B, s.pos, s.C, s.ts, s.fz, s.sa, s.sb, s.su, s.tsm)
    return len(set(ins[:, 0].tolist())) if len(ins) else 0


@needs_numba
@pytest.mark.parametrize("d, seed, compiled_insert", [(2, 0, False), (3, 1, False), (2, 2, True), (2, 3, True)])
def test_scan_fill_gives_the_former_passes(d, seed, compiled_insert):
    """Every array of the two Stores equal after every merge; merges where some rows fit their
    capacity and others do not; explicit cells change only where their step strictly rose."""
    rng = np.random.default_rng([d, seed])
    L = 30
    so, sn = _pair(L, d, rng)
    ids = so.ids
    mixed = fitted = 0
    for t in range(1, 30):
        x = _step(rng, t, L, d, ids)
        if x is None:
            continue
        R, S, TS, inv, boff, B = x
        if t % 4 == 3:                       # the step mirror only a lower bound: lowered in places
            a, u = rng.integers(0, L, 40), rng.integers(0, L, 40)
            ok = (a != u) & (so.pos[a, u] >= 0)
            for st in (so, sn):
                st.tsm[a[ok], u[ok]] = -1
        before = {f: getattr(sn, f).copy() for f in ("C", "ts", "fz", "sa", "sb", "su")}
        n0, cnt0, k0 = sn.cnt.copy(), sn.cnt.copy(), sn.K
        _old(so, R, S, inv, boff, B)
        over = _new(sn, R, S, inv, boff, B, compiled_insert)
        assert store_differ(so, sn) == [], t
        added = np.flatnonzero(sn.cnt > n0)
        fitted += len(added) > over
        mixed += 0 < over < len(added)
        for a in range(L):                   # the cells explicit before: changed only with a newer step
            c = np.arange(cnt0[a])
            rose = sn.ts[a, c] > before["ts"][a, c]
            for f in ("C", "fz", "sa", "sb", "su"):
                same = getattr(sn, f)[a, c] == before[f][a, :k0][c]
                assert (same.reshape(len(c), -1).all(axis=1) | rose).all() if len(c) else True, (t, a, f)
            assert (sn.ts[a, c] >= before["ts"][a, c]).all()
    assert fitted >= 5 and mixed >= 1 and sn.K == L


@needs_numba
def test_scan_fill_takes_the_merge_only_in_receiver_order():
    """``kernels_merge.merge`` takes scan_fill for deliveries sorted by receiver only: in another
    order a receiver's deliveries are several runs, and an insertion per run would put its cells in
    another column order than numpy's one insertion (checked: the former passes then)."""
    calls = []
    real = kernels_merge.scan_fill
    rng = np.random.default_rng(11)
    so, sn = _pair(20, 2, rng)
    x = _step(rng, 3, 20, 2, so.ids, foreign=False)     # (numpy's merge: every uid in the team)
    R, S, TS, inv, boff, B = x
    o = rng.permutation(len(R))
    try:
        kernels_merge.scan_fill = lambda *a: (calls.append(1), real(*a))[1]
        from conftest import store_team
        starts = {int(u): p for u, p in zip(so.ids, so.P)}
        for order in (np.arange(len(R)), o):
            st, team = store_team(list(starts), starts)
            ref, rteam = store_team(list(starts), starts)
            msgs = np.empty(len(R), object)
            from setsynth.runtime.messages import Message
            blocks = {}
            for k in range(len(R)):
                key = int(inv[k])
                if key not in blocks:
                    m = Message(int(so.ids[S[k]]), int(TS[k]), np.zeros(4), B[boff[key], 4:6], "grid", -1, 0, -1, 1,
                                np.eye(2)[1])
                    m.__dict__["_block"] = B[boff[key]:boff[key + 1]]
                    blocks[key] = m
                msgs[k] = blocks[key]
            args = (R[order], S[order], TS[order], msgs[order])
            from setsynth.runtime.batch import merge_inboxes
            merge_inboxes(ref, rteam, *args, compiled=False)
            merge_inboxes(st, team, *args, compiled=True)
            assert store_differ(ref, st) == []
    finally:
        kernels_merge.scan_fill = real
    assert calls == [1]


def _materialise_former(s, rows, p, need):
    """The former ``Store.materialise`` (every row whose ball does not cover asks the k-d tree, a
    row with every other UAV explicit too): the reference of the one that skips those."""
    from setsynth.runtime.knowledge import SLACK, _finite, _widen
    rows = np.asarray(rows, np.int64)
    p = np.asarray(p, float).reshape(len(rows), s.d)
    if s._full and _finite(p, need):
        return
    need = np.broadcast_to(np.asarray(need, float), rows.shape)
    todo = np.flatnonzero(~s.covers(rows, p, need))
    if not len(todo):
        return
    r, q = rows[todo], p[todo]
    rad = _widen(need[todo]) + SLACK
    hits = s._sh.tree().query_ball_point(q, rad, return_sorted=True)
    lens = np.array([len(h) for h in hits], np.int64)
    u = np.array([x for h in hits for x in h], np.int64)
    a = np.repeat(r, lens)
    keep = u != s.owner[a]
    s.insert(a[keep], u[keep], compiled=False)
    s.mc[r], s.mr[r] = q, rad
    full = s.cnt[r] >= s.L - (s.owner[r] >= 0)
    s.mr[r[full]] = np.inf
    s._full = bool(np.all(s.mr == np.inf)) and bool(np.isfinite(s.mc).all())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_materialise_of_full_rows_gives_the_former_store(seed):
    """Rows with every other UAV explicit (filled by merges, not by the tree) take their ball, the
    plane, without asking the tree: every array, ``_full`` and the answers of ``covers`` as the
    former code's, with full and partial rows, balls that cover and that do not, in every call."""
    rng = np.random.default_rng(seed)
    L = 40
    sn, so = _pair(L, 2, rng)
    asked = 0
    for step in range(25):
        a = rng.integers(0, L, 3 * L)
        u = rng.integers(0, L, 3 * L)
        if step % 5 == 2:                              # some rows filled whole (as merges fill them)
            a = np.repeat(rng.choice(L, 4, replace=False), L)
            u = np.tile(np.arange(L), 4)
        keep = a != u
        for s in (sn, so):
            s.insert(a[keep], u[keep], compiled=False)
        rows = rng.choice(L, int(rng.integers(1, L + 1)), replace=False)
        p = rng.uniform(-60, 60, (len(rows), 2))
        need = rng.uniform(0, 40, len(rows)) if rng.random() < 0.7 else float(rng.uniform(0, 200))
        q0 = sn.requeries
        sn.materialise(rows, p, need)
        _materialise_former(so, rows, p, need)
        asked += sn.requeries - q0
        assert store_differ(sn, so) == [] and sn._full == so._full, step
        pr = rng.uniform(-60, 60, (L, 2))
        assert (sn.covers(np.arange(L), pr, 5.0) == so.covers(np.arange(L), pr, 5.0)).all()
    assert asked > 0 and sn._full and (sn.mr == np.inf).all()


def test_a_table_makes_its_own_store_only_when_used():
    """``Knowledge`` makes its one-row Store on the first use of its table: attached first (the
    batched set-up) it never makes one, and the team Store is the one that attaching a made (empty)
    Store gives; used first, its own Store is the constructor's former one (every UAV implicit)."""
    import copy

    from setsynth.runtime.knowledge import Knowledge
    rng = np.random.default_rng(3)
    ids = [2, 5, 9, 11, 17]
    starts = {u: rng.uniform(-9, 9, 2) for u in ids}
    P = np.array([starts[u] for u in ids])
    lazy, eager = Store(ids, P), Store(ids, P)
    kl = [Knowledge(u, starts) for u in ids]
    ke = [Knowledge(u, starts) for u in ids]
    assert all("_s" not in k.__dict__ for k in kl)
    for k in ke:
        assert k.C.shape == (5, 2) and k._s.n == 1       # (made on use: the former constructor's)
    for r, (a, b) in enumerate(zip(kl, ke)):
        a.attach(lazy, r)
        b.attach(eager, r)
    assert store_differ(lazy, eager) == [] and len(lazy.bound) == len(eager.bound) == 5
    for r, k in enumerate(kl):
        assert k._s is lazy and k._r == r and k.C.base is lazy.C and k.ts.base is lazy.ts
        assert np.array_equal(k.reference(ids[(r + 1) % 5]), starts[ids[(r + 1) % 5]])
    lone = Knowledge(9, starts)
    own = Store(ids, P, owners=[2])
    got = lone.logical()
    assert lone._s.shape == own.shape and np.array_equal(lone._s.pos, own.pos) and np.array_equal(lone._s.tsm, own.tsm)
    assert np.array_equal(got["C"], P[[0, 1, 3, 4]]) and (got["ts"] == -1).all()
    assert not hasattr(lone, "no_such_thing")
    c = copy.deepcopy(Knowledge(2, starts))
    assert "_s" not in c.__dict__ and c.ts.shape == (5,)
