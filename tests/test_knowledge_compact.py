"""Compact knowledge tables (issue 9): the stored table keeps only explicit UAVs, the logical one is
the dense table of docs §7.1. Every filter (rows, evidence, relay) must answer exactly as on the
dense table — including UAVs never heard of whose disk B(start, δ (t + 1)) reaches the agent late
(docs §7.3, Proposition "compact tables").

The dense reference is written here, apart: one row per other UAV, sorted by id, starts with
ts = fz = su = −1, and an entry-by-entry freshest-wins merge.
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import deliveries
from setsynth.runtime.batch import evidence_pass, relay_pass, rows_pass
from setsynth.runtime.knowledge import RELAY_MAX, SLACK, Knowledge, Need, Store
from setsynth.runtime.messages import Message
from setsynth.runtime.separation import Shape

DELTA, AMIN, COMM, RELAY_R, RELAY_AGE = 0.5, 0.5, 6.0, 12.0, 15


def _shape():
    V = np.array([[-0.4, -0.4], [0.45, -0.4], [0.45, 0.45], [-0.4, 0.45]])
    return Shape(V)


SH = _shape()
REACH = SH.diameter + AMIN + 1e-3


def _need(cls=Need):
    return cls(DELTA, DELTA, REACH, COMM + SH.radius + SH.radius + 1.0)


class Dense:
    """The dense table of one agent, written apart from runtime/knowledge.py."""

    def __init__(self, me, starts):
        self.me = me
        self.ids = np.array(sorted(u for u in starts if u != me))
        k = len(self.ids)
        self.C = np.array([starts[u] for u in self.ids], float)
        self.ts, self.fz, self.su = np.full(k, -1), np.full(k, -1), np.full(k, -1)
        self.sa, self.sb = np.zeros((k, 2)), np.zeros(k)

    def read(self, inbox):
        for m in sorted((m for m in inbox if m.sender != self.me), key=lambda m: (m.sender, m.t)):
            for uid, r, ts, fz, sd in ((m.sender, m.ref, m.t, m.frozen, m.side),) + tuple(m.relay):
                if uid == self.me:
                    continue
                i = int(np.searchsorted(self.ids, uid))
                if ts > self.ts[i]:
                    self.C[i], self.ts[i], self.fz[i] = r, ts, fz
                    if sd is None:
                        self.sa[i], self.sb[i], self.su[i] = 0.0, 0.0, -1
                    else:
                        self.sa[i], self.sb[i], self.su[i] = sd[0], sd[1], sd[2]

    def tab(self):
        return (self.ids[None], self.C[None], self.ts[None], self.fz[None], self.sa[None], self.sb[None],
                self.su[None])


def _msg(s, t, r, relay=(), frozen=-1, side=None):
    return Message(s, t, np.zeros(4), np.asarray(r, float), "grid", -1, 0, -1, 1, np.array([0, 1.0]),
                   relay=relay, frozen=frozen, side=side)


def _inbox(rng, t, heard, me):
    """A few messages sent before t, from and about UAVs of ``heard`` only (the others stay implicit)."""
    out = []
    for _ in range(int(rng.integers(0, 4))):
        s = int(rng.choice([u for u in heard if u != me]))
        ts = int(rng.integers(max(0, t - 3), t)) if t > 0 else None
        if ts is None:
            continue
        relay = tuple((int(u), rng.uniform(-30, 30, 2), int(rng.integers(-1, ts + 1)), int(rng.integers(-1, ts + 3)),
                       None if rng.random() < 0.5 else (np.array([1.0, 0.0]), float(rng.normal()), ts + 4))
                      for u in rng.choice(heard, int(rng.integers(0, 4)), replace=False))
        side = None if rng.random() < 0.6 else (np.array([0.0, 1.0]), float(rng.normal()), ts + 3)
        out.append(_msg(s, ts, rng.uniform(-30, 30, 2), relay, int(rng.integers(-1, ts + 2)), side))
    return out


def _fly(need, seed, steps=160, L=70, check=True, near=True):
    """One agent's table, compact and dense, over ``steps`` steps: the mismatching steps and how
    many (step, UAV) rows/evidence entries were about UAVs never heard of whose start lies farther
    than the first step's need (their disk reached the agent late)."""
    rng = np.random.default_rng(seed)
    ids = list(range(3, 3 + 2 * L, 2))                   # not 0..L−1: ids are not rows
    ang, rad = rng.uniform(0, 2 * np.pi, L), 80 * np.sqrt(rng.uniform(0, 1, L))
    starts = {u: np.array([rad[k] * np.cos(ang[k]), rad[k] * np.sin(ang[k])]) for k, u in enumerate(ids)}
    me = ids[0]
    starts[me] = np.zeros(2)
    heard = [u for u in ids if rng.random() < 0.3] + [me, ids[1]]
    kn, dn = Knowledge(me, starts), Dense(me, starts)
    r = starts[me].copy()
    bad, late = [], 0
    r0 = need.before(0)
    for t in range(steps):
        box = _inbox(rng, t, heard, me)
        kn.read(box)
        dn.read(box)
        kn.materialise(r, need.before(t))
        got = rows_pass(t, r[None], kn.cols[None], kn.C[None], kn.ts[None], kn.fz[None], kn.sa[None], kn.sb[None],
                        kn.su[None], SH, DELTA, REACH, AMIN)
        want = rows_pass(t, r[None], *dn.tab(), SH, DELTA, REACH, AMIN)
        ok = all(np.array_equal(x, y) for i, (x, y) in enumerate(zip(got.of(0), want.of(0))) if i != 2)
        if near:              # the heterogeneous path's filter (it makes its own need explicit)
            nk = kn.near(t, r, DELTA, REACH)
            ok &= all(np.array_equal(x, y) for x, y in zip(nk[:3], (want.ids, dn.C[want.c], want.ages)))
        step = rng.normal(size=2)
        rn = r + DELTA * rng.uniform(0, 1) * step / np.linalg.norm(step)     # the motion bound: |Δr| <= δ
        if check:
            kn.check_cover(rn, need.after(t))
        eg = evidence_pass(t, rn[None], kn.cols[None], kn.C[None], kn.ts[None], kn.fz[None], kn.sa[None], kn.sb[None],
                           kn.su[None], got, SH, DELTA, SH.radius, COMM)
        ew = evidence_pass(t, rn[None], *dn.tab(), want, SH, DELTA, SH.radius, COMM)
        ok &= all(np.array_equal(x, y) for x, y in zip(eg[:3], ew[:3]))
        rl = kn.relay(t, rn, RELAY_R, RELAY_AGE).M
        Mw, _ = relay_pass(t, rn[None], *dn.tab(), RELAY_R, RELAY_AGE)
        ok &= np.array_equal(rl, Mw)
        if not ok:
            bad.append(t)
        never = {int(u) for u, ts in zip(dn.ids, dn.ts) if ts < 0}
        late += sum(1 for u in ew[0].tolist() if u in never and np.linalg.norm(starts[u]) > r0 + 3 * DELTA)
        r = rn
    return bad, late


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_compact_table_answers_every_filter_as_the_dense_table(seed):
    bad, late = _fly(_need(), seed)
    assert bad == []
    assert late > 20          # UAVs never heard of, far at the start, whose disk reached the agent later


class _NoGrowth(Need):
    """The materialisation radius without the disks' growth δ (t + 1): wrong for t > 0."""

    def before(self, t):
        return max(self.reach + 2 * self.delta_max, self.evidence + self.delta_max + self.delta)

    def after(self, t):
        return 0.0


def test_a_radius_without_the_disks_growth_misses_rows():
    """The comparison above can fail: drop the δ (t + 1) term and the compact table's answers differ."""
    bad, _ = _fly(_NoGrowth(*[getattr(_need(), k) for k in ("delta", "delta_max", "reach", "evidence")]), 0,
                  check=False, near=False)
    assert len(bad) > 10


def test_a_uav_never_heard_of_gets_its_row_when_its_disk_arrives():
    """Long t: UAV 9 starts 60 m away and is never heard of; its disk B(start, δ (t + 1)) comes within
    reach + δ of the agent's reference at the step the formula says, and only then it has a row."""
    starts = {1: np.zeros(2), 9: np.array([60.0, 0.0]), 4: np.array([3.0, 0.0])}
    kn = Knowledge(1, starts)
    need = _need()
    first = None
    for t in range(200):
        kn.materialise(np.zeros(2), need.before(t))
        rows = rows_pass(t, np.zeros((1, 2)), kn.cols[None], kn.C[None], kn.ts[None], kn.fz[None], kn.sa[None],
                         kn.sb[None], kn.su[None], SH, DELTA, REACH, AMIN).of(0)
        if 9 in rows[0].tolist():
            first = t
            assert rows[1][rows[0].tolist().index(9)] == t + 1          # its age: t − (−1)
            break
    want = next(t for t in range(200) if 60.0 - DELTA * (t + 1) <= REACH + DELTA)
    assert first == want
    assert kn.message(9) is None and np.array_equal(kn.reference(9), starts[9])
    assert kn.logical()["ts"].tolist() == [-1, -1]             # explicit, but still its implicit entry


def test_team_store_materialises_every_row_as_each_dense_table():
    """Several agents in one Store (the batched layout: one vectorised materialisation, columns of
    different rows made explicit in different orders), random messages: the rows of every agent
    equal its dense table's, and the Store's logical tables equal the dense ones."""
    rng = np.random.default_rng(11)
    ids = list(range(1, 41))
    starts = {u: rng.uniform(-40, 40, 2) for u in ids}
    store = Store(ids, np.array([starts[u] for u in ids]))
    kns = [Knowledge(u, starts) for u in ids]
    for k, kn in enumerate(kns):
        kn.attach(store, k)
    dns = [Dense(u, starts) for u in ids]
    need = _need()
    R = np.array([starts[u] for u in ids])
    for t in range(0, 90, 3):
        for kn, dn in zip(kns, dns):
            box = _inbox(rng, t, ids, kn.me)
            kn.read(box)
            dn.read(box)
        store.materialise(np.arange(len(ids)), R, need.before(t))
        got = rows_pass(t, R, store.col_ids, store.C, store.ts, store.fz, store.sa, store.sb, store.su, SH, DELTA,
                        REACH, AMIN)
        for k, dn in enumerate(dns):
            want = rows_pass(t, R[k:k + 1], *dn.tab(), SH, DELTA, REACH, AMIN).of(0)
            for i, (x, y) in enumerate(zip(got.of(k), want)):
                if i != 2:                                    # (table columns differ: compact vs dense)
                    assert np.array_equal(x, y), (t, k, i)
            lg = kns[k].logical()
            assert np.array_equal(lg["C"], dn.C) and np.array_equal(lg["ts"], dn.ts)
            assert np.array_equal(lg["fz"], dn.fz) and np.array_equal(lg["su"], dn.su)
        R = R + rng.uniform(-1, 1, R.shape) * DELTA / np.sqrt(2)
    assert store.K < len(ids) - 1 or store.cnt.min() < len(ids) - 1


def test_queries_see_the_logical_table():
    """reference, message, known, ages, centres: an implicit UAV is its start, no message, age t + 1."""
    starts = {u: np.array([float(u), 2.0 * u]) for u in (2, 5, 7, 11)}
    kn = Knowledge(5, starts)
    assert kn.ids.tolist() == [2, 7, 11] and kn._s.cnt[0] == 0           # nothing explicit yet
    assert np.array_equal(kn.reference(11), starts[11]) and kn.message(11) is None and kn.known(3, 10) == {}
    assert kn.ages(4).tolist() == [5, 5, 5]
    m = _msg(11, 2, [1.0, 1.0], relay=((7, np.array([3.0, 3.0]), 1, 4, None),))
    kn.read([m])
    assert np.array_equal(kn.reference(11), [1.0, 1.0]) and kn.message(11) is m and kn.known(3, 10) == {11: m}
    assert np.array_equal(kn.centres([2, 7, 11]), [starts[2], [3.0, 3.0], [1.0, 1.0]])
    assert kn.ages(4).tolist() == [5, 0, 2]                   # 7 holds up to step 4 (its promise)
    assert kn.message(5) is None and kn.message(None) is None and kn.message(99) is None


def test_a_uav_never_heard_of_is_never_relayed():
    """A relayed entry with s = −1 (a public start) could never win a merge (the receiver's entry is
    at least as fresh), so the relay selects only references heard (s >= 0) not older than relay_age,
    within relay_radius — checked against that rule written here, on the compact and the dense table;
    before, every start within the radius took a window slot for the first relay_age steps."""
    n = 2 * RELAY_MAX + 3
    starts = {u: np.array([0.3 * u, 0.0]) for u in range(1, n + 2)}
    kn, dn = Knowledge(1, starts), Dense(1, starts)
    heard = {}                                          # uid -> the step its reference was heard
    for t in range(0, RELAY_AGE + 4):
        got = kn.relay(t, np.zeros(2), RELAY_R, RELAY_AGE).M
        want, _ = relay_pass(t, np.zeros((1, 2)), *dn.tab(), RELAY_R, RELAY_AGE)
        assert np.array_equal(got, want), t
        ok = sorted(u for u, s in heard.items() if s >= t - RELAY_AGE and np.hypot(*starts[u]) <= RELAY_R)
        assert got[:, 0].astype(int).tolist() == ok[:RELAY_MAX] if len(ok) <= RELAY_MAX else len(got) == RELAY_MAX
        assert set(got[:, 0].astype(int).tolist()) <= set(ok), t
        if t % 3 == 0:                                  # hear two more UAVs, at their starts
            box = [_msg(u, t, starts[u]) for u in (2 + t // 3 * 2, 3 + t // 3 * 2) if u <= n + 1]
            kn.read(box)
            dn.read(box)
            heard.update({m.sender: t for m in box})
    assert heard and max(heard.values()) >= RELAY_AGE - 2


def test_attach_keeps_the_logical_table_and_the_views_follow_a_growth():
    """A table that has heard of some UAVs moves into a team Store row unchanged (logically); when
    the Store grows, the table's arrays are views of the new arrays."""
    rng = np.random.default_rng(3)
    ids = list(range(1, 80))           # (heard of: 30 of them; the Store below stays narrower than L / 2)
    starts = {u: rng.uniform(-20, 20, 2) for u in ids}
    kn = Knowledge(4, starts)
    for t in range(1, 8):
        kn.read(_inbox(rng, t, ids[:30], 4))
    before = kn.logical()
    assert 0 < kn._s.cnt[0] < len(ids) - 1
    store = Store(ids, np.array([starts[u] for u in ids]))
    kn.attach(store, 3)
    after = kn.logical()
    for f in Store.FIELDS:
        assert (before[f] == after[f]).all() if f == "lm" else np.array_equal(before[f], after[f]), f
    K = store.K
    store.reserve(4 * K)
    assert store.K > K and kn.C.base is store.C and kn.ts.base is store.ts
    kn.ts[kn.col(ids[-1])] = 99
    assert kn.logical()["ts"][-1] == 99 and store.ts[3, kn.col(ids[-1])] == 99


def test_near_with_per_column_deltas_needs_the_steps_need():
    """Per-column δ (a heterogeneous team) describes the stored columns only: an implicit UAV with a
    larger δ_j (UAV 3 below) would be missed by a radius taken from them. ``near`` then asks for the
    step's need (what ``Agent._rows`` makes explicit: ``Need.before``), refuses to run without it or
    when it is not covered, and with it selects what the dense table selects (found by an audit)."""
    from setsynth.runtime.knowledge import near_mask
    starts = {1: np.zeros(2), 2: np.array([1.0, 0.0]), 3: np.array([30.0, 0.0]), 4: np.array([100.0, 0.0])}
    dj = {2: 0.5, 3: 5.0, 4: 0.5}                       # UAV 3 is fast
    reach, t = 2.2, 5
    kn = Knowledge(1, starts)
    kn.col(2)                                           # 2 heard of (explicit); 3 and 4 implicit
    dl = kn.per_column(np.array([dj[u] for u in kn.ids.tolist()]))
    rc = kn.per_column(np.full(len(kn.ids), reach))
    with pytest.raises(ValueError, match="need"):
        kn.near(t, np.zeros(2), dl, rc)
    need = Need(0.5, max(dj.values()), reach, 1.0).before(t)
    with pytest.raises(RuntimeError, match="not made explicit"):
        kn.near(t, np.zeros(2), dl, rc, need)           # nothing made explicit around r yet
    kn.materialise(np.zeros(2), need)
    dl = kn.per_column(np.array([dj[u] for u in kn.ids.tolist()]))     # (the columns may have moved)
    rc = kn.per_column(np.full(len(kn.ids), reach))
    ids, _, _, _ = kn.near(t, np.zeros(2), dl, rc, need)
    D = np.array([starts[u] for u in (2, 3, 4)])
    keep, _ = near_mask(t, np.zeros((1, 2)), D[None], np.full((1, 3), -1), np.full((1, 3), -1),
                        np.array([dj[u] for u in (2, 3, 4)]), reach)
    assert ids.tolist() == [u for u, k in zip((2, 3, 4), keep[0]) if k] == [2, 3]


def test_the_cover_check_fires_when_a_reference_leaves_the_explicit_ball():
    """The guard of the proposition: a filter about to run where the table was not made explicit raises."""
    starts = {u: np.array([3.0 * u, 0.0]) for u in range(1, 8)}
    kn = Knowledge(1, starts)
    kn.materialise(np.zeros(2), 5.0)
    kn.check_cover(np.array([0.5, 0.0]), 5.0)          # within SLACK: covered
    with pytest.raises(RuntimeError, match="not made explicit"):
        kn.check_cover(np.array([SLACK + 1.0, 0.0]), 5.0)


class _DenseD(Dense):
    """:class:`Dense` in any dimension (side axes of length d)."""

    def __init__(self, me, starts, d):
        super().__init__(me, starts)
        self.sa = np.zeros((len(self.ids), d))


@pytest.mark.parametrize("d", [2, 3])
def test_team_merge_with_delays_ties_and_growth_equals_the_dense_merge(d):
    """``merge_inboxes`` on a team Store that starts small and grows inside the merge, in 2-D and 3-D,
    with deliveries up to 3 steps late, tied steps, relayed entries about the receiver itself, hold
    and side promises: every agent's logical table equals an entry-by-entry dense merge after every
    step; the int32 step mirror equals the steps (a lower bound is all the merge needs) and the
    receiver's own cell is never written (ported from an audit's fuzzer)."""
    from setsynth.runtime.batch import merge_inboxes
    rng = np.random.default_rng(d)
    L = 30
    ids = sorted(rng.choice(np.arange(1, 300), L, replace=False).tolist())
    starts = {u: rng.uniform(-50, 50, d) for u in ids}
    store = Store(ids, np.array([starts[u] for u in ids]))
    team = [Knowledge(u, starts) for u in ids]
    for k, kn in enumerate(team):
        kn.attach(store, k)
    dense = [_DenseD(u, starts, d) for u in ids]
    K0, sent = store.K, {}
    for t in range(25):
        sent[t] = []
        for s in range(L):
            rel = tuple((int(u), rng.uniform(-50, 50, d), int(rng.integers(max(0, t - 4), t + 1)),
                         int(rng.integers(-1, t + 3)),
                         None if rng.random() < 0.5 else (rng.normal(size=d), float(rng.normal()), t + 5))
                        for u in rng.choice(ids, int(rng.integers(0, 6)), replace=False))
            side = None if rng.random() < 0.6 else (rng.normal(size=d), float(rng.normal()), t + 3)
            sent[t].append(Message(ids[s], t, np.zeros(2 * d), rng.uniform(-50, 50, d), "grid", -1, 0, -1, 1,
                                   np.eye(d)[1], relay=rel, frozen=int(rng.integers(-1, t + 2)), side=side))
        p = 0.03 + 0.1 * rng.random()
        due = sorted((r, s, ts) for ts in range(max(0, t - 3), t) for s in range(L) for r in range(L)
                     if r != s and rng.random() < p)
        merge_inboxes(store, team, *deliveries(due, sent))
        for k in range(L):
            dense[k].read([sent[ts][s] for r, s, ts in due if r == k])
        for k, (kn, dn) in enumerate(zip(team, dense)):
            lg = kn.logical()
            for f in ("C", "ts", "fz", "su", "sa", "sb"):
                assert np.array_equal(lg[f], getattr(dn, f)), (t, k, f)
            tr = store.row_of_uid[np.asarray(dn.ids)]
            assert np.array_equal(store.tsm[k, tr], dn.ts), (t, k)
            assert store.tsm[k, k] == np.iinfo(np.int32).max and store.pos[k, k] == -1
            assert kn.C.base is store.C                 # the views follow every growth
    assert store.K > K0                                 # the Store grew inside the merges
