"""The compiled inbox merge (runtime/kernels_merge.py) against the numpy one (batch.merge_inboxes'
reference path): the same random deliveries into two team Stores, one per path, and every array of
the two Stores equal after every step (np.array_equal; the latest messages by identity), also the
topology the event logs taught each agent.

The deliveries (ported from tests/test_knowledge_compact.py's team-merge fuzzer): 2-D and 3-D, up to
3 steps late, relayed entries with tied steps (a narrow range of steps), about the receiver itself,
about UAVs the receiver never heard of (implicit cells; also with step −1, which never wins and must
not make a cell explicit), a Store that starts with 8 columns and grows inside the merge, and a
step mirror ``tsm`` lowered below the table's steps in places (a lower bound is all the merge needs).
"""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from conftest import deliveries, store_differ, store_team
from setsynth.runtime import kernels, kernels_merge
from setsynth.runtime.batch import merge_inboxes
from setsynth.runtime.knowledge import Knowledge
from setsynth.runtime.messages import Message, Relay, pack_blocks

needs_numba = pytest.mark.skipif(not kernels.enabled(), reason="numba not installed (extra 'fast') or SETSYNTH_JIT=0")

EVENTS = (("detect", 0), ("aggregate", 0, 1, 7), ("detect", 1), ("disaggregate", 0, 1, 7), ("aggregate", 1, 2, 9))


def _messages(rng, t, ids, d, packed):
    """One message from every UAV at step t; ``packed``: their blocks built at once (pack_blocks,
    the batched path's layout: views of one array), else each message's own ``_block``."""
    L = len(ids)
    out = []
    for s in range(L):
        rel = tuple((int(u), rng.uniform(-50, 50, d), int(rng.integers(max(-1, t - 3), t + 1)),
                     int(rng.integers(-1, t + 3)),
                     None if rng.random() < 0.5 else (rng.normal(size=d), float(rng.normal()), t + 5))
                    for u in rng.choice(ids, int(rng.integers(0, 7)), replace=False))
        side = None if rng.random() < 0.6 else (rng.normal(size=d), float(rng.normal()), t + 3)
        ev = EVENTS[:int(rng.integers(0, len(EVENTS) + 1))]
        out.append(Message(ids[s], t, np.zeros(2 * d), rng.uniform(-50, 50, d), "grid", -1, 0, -1, 1, np.eye(d)[1],
                           events=ev, relay=Relay.of(rel, d) if packed else rel,
                           frozen=int(rng.integers(-1, t + 2)), side=side))
    if packed:
        M = np.concatenate([m.relay.M for m in out])
        pack_blocks(out, M, np.concatenate([[0], np.cumsum([len(m.relay) for m in out])]))
    return out




def _fly(d, seed, steps=25, L=30, shuffled=False):
    """Both paths on the same deliveries; yields (t, differing arrays, K before and after the merge).
    ``shuffled``: the deliveries in a random order (not ``Network.due``'s), the merge order then."""
    rng = np.random.default_rng([d, seed])
    ids = sorted(rng.choice(np.arange(1, 300), L, replace=False).tolist())
    starts = {u: rng.uniform(-50, 50, d) for u in ids}
    (sn, tn), (sc, tc) = store_team(ids, starts), store_team(ids, starts)
    sent = {}
    for t in range(steps):
        sent[t] = _messages(rng, t, ids, d, packed=t % 2 == 0)
        p = 0.03 + 0.15 * rng.random()
        due = sorted((r, s, ts) for ts in range(max(0, t - 3), t) for s in range(L) for r in range(L)
                     if r != s and rng.random() < p)
        if not due:
            continue
        if shuffled:
            due = [due[i] for i in rng.permutation(len(due))]
        if t % 3 == 2:            # the step mirror is only a lower bound: lower some of it, in both Stores
            a, u = rng.integers(0, L, 40), rng.integers(0, L, 40)
            ok = (a != u) & (sn.pos[a, u] >= 0)
            for st in (sn, sc):
                st.tsm[a[ok], u[ok]] = -1
        k0, n0 = sc.K, int(sc.cnt.sum())
        merge_inboxes(sn, tn, *deliveries(due, sent), compiled=False)
        merge_inboxes(sc, tc, *deliveries(due, sent), compiled=True)
        bad = store_differ(sn, sc)
        for a, b in zip(tn, tc):
            if (a.detected, a.aggregated, a.exited, a.log) != (b.detected, b.aggregated, b.exited, b.log):
                bad.append("events")
                break
            if a.C.base is not sn.C or b.C.base is not sc.C:
                bad.append("views")
                break
        yield t, bad, (k0, sc.K, int(sc.cnt.sum()) - n0), (sn, sc, tn)


@needs_numba
@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("seed", [0, 1])
def test_compiled_merge_gives_the_numpy_store(d, seed):
    """Every Store array, the latest messages and the events learned: equal after every step."""
    grew, inserted = False, 0
    for step in _fly(d, seed):
        t, bad, (k0, k1, new), _ = step
        assert bad == [], (t, bad)
        grew |= k1 > k0
        inserted += new > 0
    _, sc, tn = step[3]
    assert grew                                   # the Store grew inside a compiled merge
    assert inserted >= 5                          # implicit cells made explicit in several merges
    assert kernels.path() == "numba"
    assert all(kn.log for kn in tn)               # every agent learned events
    assert (sc.tsm == np.iinfo(np.int32).max).sum() == sc.L       # the receivers' own cells untouched


@needs_numba
def test_compiled_merge_in_any_order():
    """Deliveries in a random order (a (receiver, sender) cell's deliveries no longer neighbours:
    ``latest``'s other branch, with its own scratch): still the numpy Store, step by step."""
    for step in _fly(2, 3, steps=12, shuffled=True):
        t, bad = step[:2]
        assert bad == [], (t, bad)
    sn, sc, _ = step[3]
    assert (sc.lt >= 0).sum() > sc.L and sc.scratch is None        # (latest messages kept; no Store scratch)


@needs_numba
def test_compiled_merge_of_a_lone_table_and_of_nothing():
    """A one-row Store (``Knowledge``'s own, no owner column) and an empty step: the same as numpy."""
    rng = np.random.default_rng(5)
    ids = list(range(1, 12))
    starts = {u: rng.uniform(-10, 10, 2) for u in ids}
    sent = {t: _messages(rng, t, ids, 2, packed=False) for t in range(4)}
    due = [(0, s, ts) for ts in range(3) for s in range(1, 11)]
    a, b = Knowledge(1, starts), Knowledge(1, starts)
    R, S, TS, M = deliveries(due, sent)
    merge_inboxes(a._s, [a], np.zeros_like(R), S, TS, M, compiled=False)
    merge_inboxes(b._s, [b], np.zeros_like(R), S, TS, M, compiled=True)
    assert store_differ(a._s, b._s) == []
    e = np.zeros(0, np.int64)
    merge_inboxes(b._s, [b], e, e, e, np.empty(0, object), compiled=True)
    assert store_differ(a._s, b._s) == []


def test_the_size_rule():
    """Below ``MIN_DELIVERIES`` deliveries (here 100 a step) the merge stays on numpy and numba is
    never imported (the reference mission does not pay its start); from it on (the threshold
    lowered to 50 for the test), the compiled merge runs when numba is available; and once a compiled
    kernel ran in the process, small steps are compiled too (its start is paid). A fresh process."""
    code = """
import sys, numpy as np
sys.path.insert(0, {tests!r})
from conftest import deliveries
from setsynth.runtime import kernels, kernels_merge
from setsynth.runtime.batch import merge_inboxes
from setsynth.runtime.knowledge import Knowledge, Store
from setsynth.runtime.messages import Message
ids = list(range(1, 12))
starts = {{u: np.array([float(u), 0.0]) for u in ids}}
store = Store(ids, np.array([starts[u] for u in ids]))
team = [Knowledge(u, starts) for u in ids]
for k, kn in enumerate(team):
    kn.attach(store, k)
sent = {{t: [Message(u, t, np.zeros(4), starts[u] + t, "grid", -1, 0, -1, 1, np.array([0, 1.0])) for u in ids]
        for t in range(3)}}
due = lambda t, n: [(r, s, t) for r in range(11) for s in range(11) if r != s][:n]
calls = []
real = kernels_merge.merge
kernels_merge.merge = lambda *a: (calls.append(len(a[2])), real(*a))
merge_inboxes(store, team, *deliveries(due(0, 100), sent))
out = ["numba" in sys.modules, kernels.path(), list(calls)]
kernels_merge.MIN_DELIVERIES = 50
merge_inboxes(store, team, *deliveries(due(1, 100), sent))
kernels_merge.MIN_DELIVERIES = 10 ** 9
merge_inboxes(store, team, *deliveries(due(2, 20), sent))
print(repr(out + [kernels.path(), calls, int((store.ts == 2).sum()), kernels.enabled()]))
"""
    from pathlib import Path
    res = subprocess.run([sys.executable, "-c", code.format(tests=str(Path(__file__).parent))],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    got = eval(res.stdout.strip().splitlines()[-1])
    assert got[:3] == [False, "numpy", []]
    if got[-1]:                                  # (numba available in that process)
        assert got[3:] == ["numba", [100, 20], 20, True]
    else:
        assert got[3:] == ["numpy", [], 20, False]


def test_the_run_file_records_the_path(reference, tmp_path):
    """``/@kernels``: the path this process took (docs/contract-runtime.md)."""
    import h5py

    from setsynth.runtime import simulate
    out = tmp_path / "r.h5"
    simulate(reference.scenario, reference, seed=0, steps=3, output=out)
    with h5py.File(out, "r") as f:
        assert f.attrs["kernels"] == kernels.path() and kernels.path() in ("numpy", "numba")


def test_the_budget_rule(monkeypatch):
    """Rent or buy: small steps stay on numpy until ``BUDGET`` deliveries were merged on numpy; a
    step of ``MIN_DELIVERIES`` switches at once; once a kernel ran, every size; never when disabled."""
    if not kernels.enabled():
        pytest.skip("numba not installed (extra 'fast')")
    monkeypatch.setattr(kernels, "_USED", False)
    monkeypatch.setattr(kernels_merge, "_merged", 0)
    assert not kernels_merge.use(kernels_merge.MIN_DELIVERIES - 1)
    assert kernels_merge.use(kernels_merge.MIN_DELIVERIES)
    monkeypatch.setattr(kernels_merge, "_merged", 0)
    small = 4800                                     # L = 100's deliveries a step
    n = -(-kernels_merge.BUDGET // small)            # steps until the budget is reached
    assert not any(kernels_merge.use(small) for _ in range(n - 1))
    assert kernels_merge.use(small)
    monkeypatch.setattr(kernels_merge, "_merged", 0)
    monkeypatch.setattr(kernels, "_USED", True)      # a kernel already ran: its start is paid
    assert kernels_merge.use(1)
    monkeypatch.setenv("SETSYNTH_JIT", "0")
    assert not kernels_merge.use(10 ** 9)
