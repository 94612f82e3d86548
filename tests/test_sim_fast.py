"""The simulator loop's cheaper forms (issue 9) against the forms they replace, bit for bit.

Each test runs the new code and the code it replaced (kept here, or reachable through a switch) on
the same random data, ties and NaNs included, and compares every output array exactly:

* the small-step merge (every delivery's entries, no padding) and the padded one;
* the pair memory of ``/safety`` updated in place (:func:`~runtime.safety._upsert`) and rebuilt by
  a sort (``_latest_per_key``); the compiled per-pair choice and memory (numba) and the numpy ones;
* ``messages.own_rows`` and the ``Relay.pack`` it replaced;
* ``Store.covers`` answering at once when every ball is everything, and its formula.
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import deliveries, store_arrays, store_team
from setsynth.runtime import batch, kernels, safety
from setsynth.runtime.batch import merge_inboxes
from setsynth.runtime.knowledge import Store, _widen
from setsynth.runtime.messages import Message, Relay, own_rows, pack_blocks
from setsynth.runtime.separation import rownorm

ARRAYS = store_arrays()
EVENTS = (("detect", 0), ("aggregate", 0, 1, 7), ("detect", 1), ("disaggregate", 0, 1, 7))


# ------------------------------------------------------------------ the merge: small and padded


def _messages(rng, t, ids, d):
    out = []
    for s in range(len(ids)):
        rel = tuple((int(u), np.round(rng.uniform(-50, 50, d), 1), int(rng.integers(max(-1, t - 3), t + 1)),
                     int(rng.integers(-1, t + 3)),
                     None if rng.random() < 0.5 else (rng.normal(size=d), float(rng.normal()), t + 5))
                    for u in rng.choice(ids, int(rng.integers(0, 7)), replace=False))
        side = None if rng.random() < 0.6 else (rng.normal(size=d), float(rng.normal()), t + 3)
        out.append(Message(ids[s], t, np.zeros(2 * d), rng.uniform(-50, 50, d), "grid", -1, 0, -1, 1, np.eye(d)[1],
                           events=EVENTS[:int(rng.integers(0, len(EVENTS) + 1))], relay=Relay.of(rel, d),
                           frozen=int(rng.integers(-1, t + 2)), side=side))
    if t % 2:                         # the batched path's layout: blocks as views of one array
        M = np.concatenate([m.relay.M for m in out])
        pack_blocks(out, M, np.concatenate([[0], np.cumsum([len(m.relay) for m in out])]))
    return out


@pytest.mark.parametrize("d", [2, 3])
def test_small_step_merge_gives_the_padded_merges_store(d, monkeypatch):
    """Deliveries from up to three sending steps (one sender's messages of several steps in one
    inbox), relays that disagree at equal steps (the first in merge order wins), step mirrors
    lowered below the tables' steps, implicit cells made explicit, the Store growing: after every
    step both merges leave every Store array, latest message and event log the same."""
    rng = np.random.default_rng(d)
    L = 14
    ids = sorted(rng.choice(np.arange(1, 100), L, replace=False).tolist())
    starts = {u: rng.uniform(-50, 50, d) for u in ids}
    (sa_, ta), (sb_, tb) = store_team(ids, starts), store_team(ids, starts)
    sent, grew, singles = {}, False, 0
    for t in range(30):
        sent[t] = _messages(rng, t, ids, d)
        p = 0.1 + 0.5 * rng.random()
        span = 1 if t % 3 else 3            # (one sending step: the latest-message shortcut)
        due = sorted((r, s, ts) for ts in range(max(0, t - span), t) for s in range(L) for r in range(L)
                     if r != s and rng.random() < p)
        if not due:
            continue
        if t % 4 == 3:
            a, u = rng.integers(0, L, 30), rng.integers(0, L, 30)
            ok = (a != u) & (sa_.pos[a, u] >= 0)
            for st in (sa_, sb_):
                st.tsm[a[ok], u[ok]] = -1
        k0 = sa_.K
        singles += len({x[2] for x in due}) == 1
        monkeypatch.setattr(batch, "SMALL_MERGE", 1 << 30)
        merge_inboxes(sa_, ta, *deliveries(due, sent), compiled=False)
        monkeypatch.setattr(batch, "SMALL_MERGE", 0)
        merge_inboxes(sb_, tb, *deliveries(due, sent), compiled=False)
        grew |= sa_.K > k0
        for f in ARRAYS:
            x, y = getattr(sa_, f), getattr(sb_, f)
            if f == "lm":
                assert x.shape == y.shape and all(p is q for p, q in zip(x.ravel(), y.ravel())), (t, f)
            else:
                assert x.dtype == y.dtype and np.array_equal(x, y), (t, f)
        for a, b in zip(ta, tb):
            assert (a.detected, a.aggregated, a.exited, a.log) == (b.detected, b.aggregated, b.exited, b.log)
    assert grew and singles >= 5


# ------------------------------------------------------------------ the /safety pair memory
def _sorted_unique(rng, n, top):
    return np.unique(rng.integers(0, top, n)).astype(np.int64)


def test_upsert_equals_the_sorted_rebuild():
    rng = np.random.default_rng(3)
    for it in range(300):
        top = int(rng.integers(1, 80))
        key = _sorted_unique(rng, int(rng.integers(0, 60)), top) if it % 7 else np.zeros(0, np.int64)
        new = _sorted_unique(rng, int(rng.integers(0, 60)), top) if it % 11 else np.zeros(0, np.int64)
        vals = (rng.normal(size=len(key)), rng.integers(-1, 9, len(key)), rng.integers(-1, 9, len(key)))
        nv = (np.where(rng.random(len(new)) < 0.2, np.nan, rng.normal(size=len(new))),
              rng.integers(-1, 9, len(new)), rng.integers(-1, 9, len(new)))
        want = safety._latest_per_key(np.concatenate([key, new]),
                                      *(np.concatenate([v, w]) for v, w in zip(vals, nv)))
        got = safety._upsert(key, tuple(v.copy() for v in vals), new, nv)
        assert len(got) == 4
        for w, g in zip(want, got):
            assert w.dtype == g.dtype and np.array_equal(w, g, equal_nan=True), it


def _evidence_run(rng, L, steps, compiled, monkeypatch):
    """An Evidence fed random flat certificates (a pair any number of times, NaN, −inf and ties)
    and random pairs in range; returns its table and its memory."""
    from setsynth.runtime.separation import Shape
    sh = Shape(np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]]))
    ids = sorted(rng.choice(np.arange(1, 5 * L), L, replace=False).tolist())
    starts = {u: rng.uniform(0, 3 * L ** 0.5, 2) for u in ids}
    ev = safety.Evidence(ids, starts, sh, 4.0)
    monkeypatch.setattr(safety, "COMPILED", 0 if compiled else 1 << 60)
    if compiled:
        monkeypatch.setattr(safety.kernels, "path", lambda: "numba")
    for t in range(steps):
        moved = rng.random(L) < 0.7
        E = int(rng.integers(0, 6 * L))
        A = np.sort(rng.integers(0, L, E))
        other = (A + rng.integers(1, L, E)) % L
        bound = np.round(rng.uniform(-1, 2, E), 1)
        bound[rng.random(E) < 0.05] = np.nan
        bound[rng.random(E) < 0.05] = -np.inf
        ages = rng.integers(0, 4, E)
        allp = np.array([(a, b) for a in range(L) for b in range(a + 1, L)], np.int64).reshape(-1, 2)
        pairs = allp[rng.random(len(allp)) < 0.4]
        pairs = pairs[rng.permutation(len(pairs))][:, ::(1 if t % 2 else -1)]     # any order, either way
        recs = [{"action": "dmpc" if m else "hold"} for m in moved]
        ev.step(t, None, recs, (A, np.asarray(ids)[other], bound, ages), pairs=pairs)
    return ev.table(), (ev.key, ev.bound, ev.by, ev.age)


@pytest.mark.skipif(not kernels.enabled(), reason="numba not installed (extra 'fast') or SETSYNTH_JIT=0")
@pytest.mark.parametrize("L", [7, 40])
def test_compiled_pair_memory_equals_numpy(L, monkeypatch):
    """The compiled choice of every pair's certificate and the compiled memory update give the
    /safety rows and the pair memory of the numpy code, step after step (every key up to many
    times: both the at-most-twice and the general numpy branches are compared)."""
    calls = []
    kern = safety._pair_memory
    monkeypatch.setattr(safety, "_pair_memory", lambda *a: calls.append(1) or kern(*a))
    tabs = []
    for seed in range(4):
        a_tab, a_mem = _evidence_run(np.random.default_rng([L, seed]), L, 12, False, monkeypatch)
        assert not calls
        b_tab, b_mem = _evidence_run(np.random.default_rng([L, seed]), L, 12, True, monkeypatch)
        assert len(calls) == 12
        calls.clear()
        assert a_tab.dtype == b_tab.dtype and a_tab.tobytes() == b_tab.tobytes()
        for x, y in zip(a_mem, b_mem):
            assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True)
        tabs.append(a_tab)
    tab = np.concatenate(tabs)       # every kind of row was compared: NaN, no bound, inherited, certified
    assert np.isnan(tab["bound"]).any() and (tab["by"] == -1).any() and (tab["by"] == 0).any()
    assert ((tab["by"] > 0) & np.isfinite(tab["bound"])).any() and ((tab["by"] == 0) & (tab["age"] >= 0)).any()


# ------------------------------------------------------------------ own_rows, covers
def _own_rows_relay_pack(msgs):
    """``own_rows`` as it was: ``Relay.pack`` of per-field lists."""
    n, d = len(msgs), len(msgs[0].ref)
    sides = [m.side for m in msgs]
    none = np.zeros(d)
    return Relay.pack([m.sender for m in msgs], np.array([m.ref for m in msgs], float).reshape(n, d),
                      [m.t for m in msgs], [m.frozen for m in msgs],
                      np.array([none if sd is None else sd[0] for sd in sides], float).reshape(n, d),
                      [0.0 if sd is None else sd[1] for sd in sides],
                      [-1 if sd is None else sd[2] for sd in sides]).M


@pytest.mark.parametrize("d", [2, 3])
def test_own_rows_equals_the_relay_pack(d):
    rng = np.random.default_rng(d)
    for it in range(40):
        n = int(rng.integers(1, 9))
        p_side = (0.0, 1.0, 0.5)[it % 3]        # no side promise, all, some
        msgs = [Message(int(rng.integers(1, 500)), int(rng.integers(0, 99)), np.zeros(2 * d), rng.normal(size=d),
                        "grid", -1, 0, -1, 1, np.eye(d)[0], frozen=int(rng.integers(-1, 99)),
                        side=(rng.normal(size=d), float(rng.normal()), int(rng.integers(0, 99)))
                        if rng.random() < p_side else None) for _ in range(n)]
        got, want = own_rows(msgs), _own_rows_relay_pack(msgs)
        assert got.dtype == want.dtype and got.tobytes() == want.tobytes()


def test_covers_of_whole_plane_balls_is_its_formula():
    """Once every row's ball is everything (``Store._full``), ``covers`` answers without its
    arithmetic; with NaN or infinite points and needs it falls back to it: the answers are the
    formula's in every case."""
    rng = np.random.default_rng(0)
    ids = [1, 2, 3, 4]
    st = Store(ids, rng.uniform(0, 5, (4, 2)))
    assert st.materialise(np.arange(4), rng.uniform(0, 5, (4, 2)), 100.0) == 4
    assert st._full and np.isinf(st.mr).all()
    rows = np.arange(4)
    for p in (rng.uniform(-9, 9, (4, 2)), np.array([[np.nan, 0], [0, 0], [np.inf, 1], [-np.inf, np.inf]]),
              np.full((4, 2), 1e300)):
        for need in (3.0, 0.0, -np.inf, np.inf, np.nan, np.array([1.0, -np.inf, np.nan, 2.0])):
            with np.errstate(all="ignore"):
                want = rownorm(p - st.mc[rows]) + _widen(need) <= st.mr[rows]
                got = st.covers(rows, p, need)
            assert got.tolist() == want.tolist(), (p, need)
