"""The inbox merge made cheaper (issue 9, session 10) against the code it replaces, bit for bit.

* :func:`~.kernels_merge.merge_small` (a small step merged on Python ints) against
  ``merge_inboxes(..., compiled=False)`` (the numpy reference): random deliveries in 2-D and 3-D
  with relayed entries of tied steps, side promises, event logs, late and repeated deliveries, a
  step mirror lowered below the table's steps, Stores with every cell explicit and Stores that
  still make cells explicit (``merge_small`` declines those steps and must leave the Store as it
  was: the reference then merges them), and the steps it declines for their size or for an
  entry about a UAV without a team row;
* ``merge_inboxes``' default path takes ``merge_small`` for small steps (and stays the same);
* :func:`~.kernels_merge.scan_fill` with its deferred-entry buffer sized before the loop: the plain
  Python function (``scan_fill.py``: an undersized buffer raises there, where the compiled loop
  would write past it) and the compiled one against the former passes (``scan``, the numpy
  insertion, ``apply``), on receivers with several hundred deferred entries in one run.
"""
from __future__ import annotations

import numpy as np
import pytest
from test_fill_fast import _old, _step
from test_merge_kernel import _messages

from conftest import deliveries, store_arrays, store_differ, store_team
from setsynth.runtime import batch, kernels, kernels_merge
from setsynth.runtime.batch import merge_inboxes
from setsynth.runtime.knowledge import Store

needs_numba = pytest.mark.skipif(not kernels.enabled(), reason="numba not installed (extra 'fast') or SETSYNTH_JIT=0")


def _snapshot(s):
    return {f: getattr(s, f).copy() for f in store_arrays()} | {"K": s.K}


def _unchanged(s, snap) -> bool:
    """Every array of Store ``s`` as in ``snap`` (``lm`` by identity)."""
    if s.K != snap["K"]:
        return False
    for f in store_arrays():
        x, y = getattr(s, f), snap[f]
        if x.shape != y.shape or not (all(p is q for p, q in zip(x.ravel(), y.ravel())) if f == "lm"
                                      else np.array_equal(x, y)):
            return False
    return True


def _events(team):
    return [(k.detected, k.aggregated, k.exited, k.log) for k in team]


def _fly(d, seed, L, steps, full, dup, p=(0.3, 1.0)):
    """The reference and merge_small (declined steps: the reference) on the same deliveries, every
    step compared. ``full``: every cell made explicit first; ``dup``: some deliveries repeated."""
    rng = np.random.default_rng([d, seed, L])
    ids = sorted(rng.choice(np.arange(1, 40), L, replace=False).tolist())
    starts = {u: rng.uniform(-50, 50, d) for u in ids}
    (sr, tr), (sm, tm) = store_team(ids, starts), store_team(ids, starts)
    if full:
        a, u = np.divmod(np.arange(L * L), L)
        for st in (sr, sm):
            st.insert(a[a != u], u[a != u], compiled=False)
    sent, merged, declined = {}, 0, 0
    for t in range(steps):
        sent[t] = _messages(rng, t, ids, d, packed=t % 2 == 0)
        q = p[0] + (p[1] - p[0]) * rng.random()
        due = [(r, s, ts) for ts in range(max(0, t - 2), t) for s in range(L) for r in range(L)
               if r != s and rng.random() < q]
        if dup and due:                          # the same message delivered twice to a receiver
            due += [due[i] for i in rng.integers(0, len(due), 3)]
        due.sort()
        if not due:
            continue
        if t % 3 == 2:                           # the step mirror is only a lower bound: lowered in places
            a, u = rng.integers(0, L, 10), rng.integers(0, L, 10)
            ok = (a != u) & (sr.pos[a, u] >= 0)
            for st in (sr, sm):
                st.tsm[a[ok], u[ok]] = -1
        merge_inboxes(sr, tr, *deliveries(due, sent), compiled=False)
        snap = _snapshot(sm)
        if kernels_merge.merge_small(sm, tm, *deliveries(due, sent)):
            merged += 1
        else:
            declined += 1
            assert _unchanged(sm, snap), t
            if full:                             # (every cell explicit: declined for its size only)
                assert sum(len(m._block) for m in deliveries(due, sent)[3]) > kernels_merge.SMALL_ENTRIES
            merge_inboxes(sm, tm, *deliveries(due, sent), compiled=False)
        assert store_differ(sr, sm) == [], t
        assert _events(tr) == _events(tm), t
    return merged, declined, sr, tr


@pytest.mark.parametrize("d, seed, dup", [(2, 0, False), (2, 1, True), (3, 2, True)])
def test_merge_small_gives_the_numpy_store(d, seed, dup):
    """Every Store array, the latest messages and the events learned equal after every step; the
    tables fill (events learned, cells won) and most steps are merged by merge_small."""
    merged, declined, sr, tr = _fly(d, seed, L=6, steps=30, full=True, dup=dup)
    assert merged >= 20
    assert all(k.log for k in tr)                         # events learned
    assert (sr.ts[sr.cu < sr.L] >= 20).mean() > 0.5       # most cells won recently
    assert (sr.lt >= 0).sum() >= sr.L * (sr.L - 1) - 2    # latest messages kept


@pytest.mark.parametrize("d, seed", [(2, 3), (3, 4)])
def test_merge_small_declines_what_it_cannot_merge(d, seed):
    """Tables that still make cells explicit (implicit senders, live entries about implicit UAVs):
    those steps declined with the Store untouched, the others merged, the same Store throughout."""
    merged, declined, sr, _ = _fly(d, seed, L=12, steps=40, full=False, dup=True, p=(0.03, 0.12))
    assert merged >= 5 and declined >= 5
    assert sr.K == sr.L and sr.cnt.min() >= 6             # grew (on the reference path), cells made explicit


def _small_step(L=7, extra=0, foreign=False):
    ids = list(range(1, L + 1))
    starts = {u: np.array([float(u), 0.0]) for u in ids}
    store, team = store_team(ids, starts)
    a, u = np.divmod(np.arange(L * L), L)
    store.insert(a[a != u], u[a != u], compiled=False)
    rng = np.random.default_rng(7)
    sent = {0: _messages(rng, 0, ids, 2, packed=False)}
    if extra or foreign:
        from setsynth.runtime.messages import Message, Relay
        m = sent[0][0]
        rel = tuple((u, np.ones(2), 0, -1, None) for u in ([ids[1]] * extra + [L + 1] * foreign))
        sent[0][0] = Message(m.sender, 0, m.x, m.ref, m.mode, m.corridor, m.chain, m.j, m.level, m.heading,
                             relay=Relay.of(rel, 2))
    due = [(r, s, 0) for s in range(3) for r in range(L) if r != s]
    return store, team, deliveries(due, sent)


def test_merge_small_declines_large_steps_and_foreign_uids():
    """More than ``SMALL_ENTRIES`` entries, or an entry about a UAV without a team row (here the id
    after the team's last, a row of −1 in ``row_of_uid``): declined, nothing written."""
    store, team, x = _small_step()
    snap = _snapshot(store)
    assert kernels_merge.merge_small(store, team, *x)              # (the same step, small: merged)
    assert not _unchanged(store, snap)
    store, team, x = _small_step(extra=kernels_merge.SMALL_ENTRIES)
    snap = _snapshot(store)
    assert not kernels_merge.merge_small(store, team, *x) and _unchanged(store, snap)
    store, team, x = _small_step(foreign=True)
    snap = _snapshot(store)
    assert not kernels_merge.merge_small(store, team, *x) and _unchanged(store, snap)


def test_the_default_path_takes_merge_small(monkeypatch):
    """``merge_inboxes`` without ``compiled`` (the simulator's call), numpy chosen: small steps go
    to merge_small, and the Store is the reference's; ``compiled=False`` never takes it."""
    calls = []
    real = kernels_merge.merge_small
    monkeypatch.setattr(kernels_merge, "merge_small", lambda *a: (calls.append(len(a[2])), real(*a))[1])
    monkeypatch.setattr(kernels_merge, "use", lambda k: False)
    (s1, t1, x), (s2, t2, _) = _small_step(), _small_step()
    merge_inboxes(s1, t1, *x)
    assert calls == [len(x[0])]
    merge_inboxes(s2, t2, *x, compiled=False)
    assert calls == [len(x[0])]
    assert store_differ(s1, s2) == [] and _events(t1) == _events(t2)
    big = batch.SMALL_MERGE + 1                           # (above SMALL_MERGE deliveries: not asked)
    R = np.zeros(big, np.int64)
    merge_inboxes(s1, t1, R, R + 1, R, np.array([x[3][0]] * big, object))
    assert calls == [len(x[0])]


def _crowd(rng, L, d, t, ids, growing=False):
    """Deliveries from every other UAV to every receiver, each message relaying ~half the team: in a
    fresh Store several hundred entries a receiver's run defers (implicit cells). ``growing``:
    receiver r hears from r + 1 senders only (the first run the shortest, the last the longest)."""
    blocks, sent = [], {}
    for s in range(L):
        k = L // 2
        rows = np.zeros((k + 1, 5 + 2 * d))
        rows[0, 0], rows[0, 1] = ids[s], t - 1
        rows[1:, 0] = ids[rng.choice(L, k, replace=False)]
        rows[1:, 1] = rng.integers(t - 3, t, k)
        rows[:, 2:4] = -1
        rows[:, 4:] = rng.normal(size=(k + 1, 1 + 2 * d))
        sent[s] = len(blocks)
        blocks.append(rows)
    due = [(r, s) for r in range(L) for s in range(L) if r != s]
    if growing:
        due = [(r, s) for r, s in due if s <= r + 1]
    R, S = (np.array([x[i] for x in due], np.int64) for i in range(2))
    inv = np.array([sent[s] for _, s in due], np.int64)
    boff = np.concatenate([[0], np.cumsum([len(b) for b in blocks])]).astype(np.int64)
    return R, S, inv, boff, np.concatenate(blocks)


def _pair(L, d, rng):
    ids = np.sort(rng.choice(np.arange(1, 5 * L + 2), L, replace=False))
    P = rng.uniform(-50, 50, (L, d))
    return Store(ids, P), Store(ids, P)


def _scan_fill(f, s, R, S, inv, boff, B):
    """scan_fill (``f``: the kernel or its plain Python function), then the rows that did not fit as
    ``kernels_merge.merge`` does."""
    D, ins = f(R, S, inv, boff, B, s.row_of_uid, s.pos, s.tsm, s.C, s.ts, s.fz, s.sa, s.sb, s.su, s.cu,
               s.col_ids, s.cnt, s.ids, s.P)
    if len(ins):
        s.insert(ins[:, 0], ins[:, 1], compiled=False)
    if len(D):
        kernels_merge.apply.py(D, B, s.pos, s.C, s.ts, s.fz, s.sa, s.sb, s.su, s.tsm)


def test_scan_fill_in_python_gives_the_former_passes():
    """The plain Python scan_fill (indices checked: its buffers must hold every deferred entry of a
    run, here up to ~300) against the former passes, on crowded and on random steps."""
    rng = np.random.default_rng(11)
    L, d = 24, 2
    so, sn = _pair(L, d, rng)
    sn.reserve(L)                            # (every row fits: the deferred entries merged in the loop)
    so.reserve(L)
    R, S, inv, boff, B = _crowd(rng, L, d, 5, so.ids)
    deferred = kernels_merge.scan.py(R, S, inv, boff, B, so.row_of_uid, so.pos.copy(), so.tsm.copy(), so.C.copy(),
                                     so.ts.copy(), so.fz.copy(), so.sa.copy(), so.sb.copy(), so.su.copy())[0]
    assert np.bincount(deferred[:, 0]).max() > 200          # (one receiver's run defers hundreds)
    _old_py(so, R, S, inv, boff, B)
    _scan_fill(kernels_merge.scan_fill.py, sn, R, S, inv, boff, B)
    assert store_differ(so, sn) == []
    for t in range(6, 12):
        x = _step(rng, t, L, d, so.ids)
        if x is None:
            continue
        R, S, _, inv, boff, B = x
        _old_py(so, R, S, inv, boff, B)
        _scan_fill(kernels_merge.scan_fill.py, sn, R, S, inv, boff, B)
        assert store_differ(so, sn) == [], t


def test_scan_fill_buffer_holds_a_run_longer_than_the_first():
    """The deferred-entry buffer is sized for the longest receiver run, not the first: receivers
    hearing from more and more senders (the plain Python scan_fill, whose indices are checked)."""
    rng = np.random.default_rng(58)
    L, d = 40, 2
    so, sn = _pair(L, d, rng)
    R, S, inv, boff, B = _crowd(rng, L, d, 5, so.ids, growing=True)
    deferred = kernels_merge.scan.py(R, S, inv, boff, B, so.row_of_uid, so.pos.copy(), so.tsm.copy(), so.C.copy(),
                                     so.ts.copy(), so.fz.copy(), so.sa.copy(), so.sb.copy(), so.su.copy())[0]
    per = np.bincount(deferred[:, 0], minlength=L)
    assert per[0] < per.max() / 4                            # (the first run is far shorter)
    _old_py(so, R, S, inv, boff, B)
    _scan_fill(kernels_merge.scan_fill.py, sn, R, S, inv, boff, B)
    assert store_differ(so, sn) == []


def _old_py(s, R, S, inv, boff, B):
    D, ins = kernels_merge.scan.py(R, S, inv, boff, B, s.row_of_uid, s.pos, s.tsm, s.C, s.ts, s.fz, s.sa, s.sb,
                                   s.su)
    if len(ins):
        s.insert(ins[:, 0], ins[:, 1], compiled=False)
    if len(D):
        kernels_merge.apply.py(D, B, s.pos, s.C, s.ts, s.fz, s.sa, s.sb, s.su, s.tsm)


@needs_numba
@pytest.mark.parametrize("seed", [0, 1])
def test_compiled_scan_fill_of_crowded_runs(seed):
    """The compiled scan_fill against the former passes on crowded steps (hundreds of deferred
    entries in one run; rows that fit and, with a small capacity, rows that do not)."""
    rng = np.random.default_rng([seed, 5])
    L, d = 60, 3
    so, sn = _pair(L, d, rng)
    for t in range(4, 9):
        R, S, inv, boff, B = _crowd(rng, L, d, t, so.ids)
        _old(so, R, S, inv, boff, B)
        _scan_fill(kernels_merge.scan_fill, sn, R, S, inv, boff, B)
        assert store_differ(so, sn) == [], t
    assert sn.K == L
