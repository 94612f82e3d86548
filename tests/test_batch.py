"""The batched passes (runtime/batch.py): team-wide == one agent at a time == the direct formulas.

Every pass is checked three ways on random tables: the team-wide call, the same function called
with one agent at a time (what ``Agent`` does on the agent-by-agent path; bit for bit), and an
oracle written apart with plain loops and ``np.linalg.norm`` (the formulas of docs §7, to rounding).
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import deliveries
from setsynth.runtime import simulate
from setsynth.runtime.batch import evidence_pass, merge_inboxes, relay_pass, rows_pass
from setsynth.runtime.knowledge import RELAY_MAX, Knowledge, Store, Work, near_mask, relay_select
from setsynth.runtime.separation import MARGIN, Shape, candidate_directions, rowdot


def _tables(rng, n, K, d, t):
    """Random tables of n agents (K columns each): centres, steps, hold and side promises."""
    C = rng.uniform(-6, 6, (n, K, d))
    ts = rng.integers(-1, t, (n, K))
    fz = np.where(rng.random((n, K)) < 0.2, rng.integers(-1, t + 3, (n, K)), -1)
    sa = rng.normal(size=(n, K, d))
    sa /= np.linalg.norm(sa, axis=2, keepdims=True)
    sb = rng.normal(size=(n, K))
    su = np.where(rng.random((n, K)) < 0.4, rng.integers(t - 2, t + 3, (n, K)), -1)
    uid = np.arange(1, K + 1)[None].repeat(n, 0) + 100 * np.arange(n)[:, None]
    R = rng.uniform(-3, 3, (n, d))
    return uid, C, ts, fz, sa, sb, su, R


def _shape(d):
    V = np.array(np.meshgrid(*[[-0.4, 0.45]] * d)).reshape(d, -1).T
    V = np.vstack([V, 0.3 * np.eye(d)])              # interior points too: the hull is what counts
    return Shape(V)


def _one(arrs, k):
    return tuple(a[k:k + 1] for a in arrs)


CASES = [(2, 9, 30, 7), (3, 6, 25, 4)]


def _oracle_rows(t, r, C, ts, fz, sa, sb, su, sh, delta, reach, amin):
    """Knowledge.near + certify_rows as the formulas say, one entry at a time."""
    W = candidate_directions(len(r))
    out = []
    for k in range(len(C)):
        a = max(t - max(ts[k], fz[k]), 0)
        if np.linalg.norm(C[k] - r) - delta * a > reach + delta:
            continue
        D = r - C[k]
        E = D / np.linalg.norm(D)
        gaps = [(float(w @ D - sh.width(w[None])[0]), i) for i, w in enumerate(W)]
        g, i = max(gaps)
        n = E if float(E @ D - sh.width(E[None])[0]) >= g else W[i]
        q = float(n @ C[k] + delta * a)
        if su[k] >= t:
            ns, qs = -sa[k], -sb[k]
            if ns @ r - qs - sh.width(ns[None])[0] > n @ r - q - sh.width(n[None])[0]:
                n, q = ns, qs
        out.append((k, a, n, q, q + sh.width(n[None])[0] + amin + MARGIN))
    return out


@pytest.mark.parametrize("d,n,K,t", CASES)
def test_rows_pass_team_equals_one_agent_and_the_formulas(d, n, K, t):
    rng = np.random.default_rng(d)
    uid, C, ts, fz, sa, sb, su, R = _tables(rng, n, K, d, t)
    sh, delta, reach, amin = _shape(d), 0.7, 2.5, 0.5
    tab = (uid, C, ts, fz, sa, sb, su)
    team = rows_pass(t, R, *tab, sh, delta, reach, amin, Work(ts.shape))
    assert len(team.A) > n                            # rows against several UAVs per agent
    for k in range(n):
        one = rows_pass(t, R[k:k + 1], *_one(tab, k), sh, delta, reach, amin).of(0)
        mine = team.of(k)
        for x, y in zip(one, mine):
            assert np.array_equal(x, y)               # bit for bit
        want = _oracle_rows(t, R[k], C[k], ts[k], fz[k], sa[k], sb[k], su[k], sh, delta, reach, amin)
        ids, ages, cols, G, g, N, Q = mine
        assert cols.tolist() == [w[0] for w in want] and ages.tolist() == [w[1] for w in want]
        assert np.array_equal(ids, uid[k, cols])
        for j, (_, _, nn, q, rhs) in enumerate(want):
            assert np.allclose(N[j], nn, rtol=0, atol=1e-12) and Q[j] == pytest.approx(q, abs=1e-12)
            assert np.allclose(G[j], -nn, atol=1e-12) and g[j] == pytest.approx(-rhs, abs=1e-12)


@pytest.mark.parametrize("d,n,K,t", CASES)
def test_evidence_pass_team_equals_one_agent_and_the_formulas(d, n, K, t):
    rng = np.random.default_rng(10 + d)
    uid, C, ts, fz, sa, sb, su, R = _tables(rng, n, K, d, t)
    sh, delta, reach, amin, radius, comm = _shape(d), 0.7, 2.5, 0.5, 0.6, 4.0
    tab = (uid, C, ts, fz, sa, sb, su)
    Rn = R + rng.uniform(-0.3, 0.3, R.shape)
    w = Work(ts.shape)
    rows = rows_pass(t, R, *tab, sh, delta, reach, amin, w)
    ids, b, ag, off, AA = evidence_pass(t, Rn, *tab, rows, sh, delta, radius, comm, w)
    assert np.array_equal(AA, np.repeat(np.arange(n), np.diff(off)))
    nfar = 0
    for k in range(n):
        r1 = rows_pass(t, R[k:k + 1], *_one(tab, k), sh, delta, reach, amin)
        i1, b1, a1, _, _ = evidence_pass(t, Rn[k:k + 1], *_one(tab, k), r1, sh, delta, radius, comm)
        s = slice(off[k], off[k + 1])
        assert np.array_equal(i1, ids[s]) and np.array_equal(b1, b[s]) and np.array_equal(a1, ag[s])
        # the formulas: the rows' UAVs with the row's n (q from the table, or the side's), then the far ones
        want = []
        near = set(r1.c.tolist())
        for j, c in enumerate(r1.c.tolist()):
            nn = r1.N[j]
            q = nn @ C[k, c] + delta * r1.ages[j]
            if su[k, c] >= t and np.allclose(nn, -sa[k, c]):
                q = min(q, -sb[k, c])
            want.append((uid[k, c], nn @ Rn[k] - q - sh.width(nn[None])[0], r1.ages[j]))
        for c in range(K):
            a = max(t - max(ts[k, c], fz[k, c]), 0)
            if c in near or np.linalg.norm(C[k, c] - Rn[k]) > comm + sh.radius + radius + 1.0 + delta * a:
                continue
            e = (Rn[k] - C[k, c]) / np.linalg.norm(Rn[k] - C[k, c])
            want.append((uid[k, c], e @ Rn[k] - (e @ C[k, c] + delta * a) - sh.width(e[None])[0], a))
            nfar += 1
        assert ids[s].tolist() == [x[0] for x in want] and ag[s].tolist() == [x[2] for x in want]
        assert np.allclose(b[s], [x[1] for x in want], rtol=0, atol=1e-12)
    assert nfar > 0


def _old_relay(t, r, C, ts, radius, max_age, own=0):
    """The relay rule as written before the batched pass (np.roll of the eligible ones), the window
    staggered by the relayer's own id ``own``."""
    keep = np.flatnonzero(ts >= t - max_age)
    keep = keep[np.linalg.norm(C[keep] - r, axis=1) <= radius]
    if len(keep) > RELAY_MAX:
        off = ((t + own) * RELAY_MAX) % len(keep)
        keep = np.sort(np.roll(keep, -off)[:RELAY_MAX])
    return keep


def test_relay_pass_team_equals_the_rotating_window_of_each_agent():
    rng = np.random.default_rng(5)
    n, K, d = 6, 3 * RELAY_MAX + 7, 2
    for t in range(8, 20):
        uid, C, ts, fz, sa, sb, su, _ = _tables(rng, n, K, d, t)
        ts[:3] = t - 1                                # agents 0-2: every entry fresh (windows rotate)
        Rn = rng.uniform(-3, 3, (n, d))
        own = np.arange(n) + 1                        # the agents' own ids
        M, off = relay_pass(t, Rn, uid, C, ts, fz, sa, sb, su, 7.0, 5, Work(ts.shape), own=own)
        full = 0
        for k in range(n):
            keep = _old_relay(t, Rn[k], C[k], ts[k], 7.0, 5, own[k])
            Mk = M[off[k]:off[k + 1]]
            assert Mk[:, 0].astype(int).tolist() == uid[k, keep].tolist()
            assert np.array_equal(Mk[:, 4:4 + d], C[k, keep]) and np.array_equal(Mk[:, 1], ts[k, keep])
            assert np.array_equal(Mk[:, 2], fz[k, keep]) and np.array_equal(Mk[:, 3], su[k, keep])
            assert np.array_equal(Mk[:, 4 + d:4 + 2 * d], sa[k, keep]) and np.array_equal(Mk[:, -1], sb[k, keep])
            A, c = relay_select(t, Rn[k:k + 1], C[k:k + 1], ts[k:k + 1], 7.0, 5, own=own[k:k + 1])
            assert c.tolist() == keep.tolist()
            full += len(keep) == RELAY_MAX
        assert full >= 3


def test_relay_windows_are_staggered_by_the_relayer():
    """Two relayers with the same table and reference relay different windows at the same step
    (their own ids differ), and RELAY_MAX consecutive ids cover every eligible entry at once — the
    rule of docs §7.8 ("relays"): without the stagger, neighbours that know the same UAVs relay the
    same few of them at every step and the others age (the freeze of wide teams)."""
    rng = np.random.default_rng(9)
    K, d, t = 5 * RELAY_MAX, 2, 30
    uid, C, ts, fz, sa, sb, su, _ = _tables(rng, 1, K, d, t)
    ts[:] = t - 1                                     # every entry fresh
    C[:] = rng.uniform(-1, 1, (1, K, d))              # every entry within the radius
    n = 5                                             # five relayers with one table
    tab = [np.repeat(x, n, axis=0) for x in (uid, C, ts, fz, sa, sb, su)]
    Rn = np.zeros((n, d))
    for own in (np.arange(n) + 1, np.arange(n) + 1 + 7 * n):
        M, off = relay_pass(t, Rn, *tab, 7.0, 5, Work(tab[2].shape), own=own)
        got = [set(M[off[k]:off[k + 1], 0].astype(int).tolist()) for k in range(n)]
        assert all(len(g) == RELAY_MAX for g in got)
        assert len(set().union(*got)) == n * RELAY_MAX == K        # disjoint windows, all entries
    M, off = relay_pass(t, Rn, *tab, 7.0, 5, Work(tab[2].shape))   # no stagger: all relay the same
    assert len({tuple(M[off[k]:off[k + 1], 0].tolist()) for k in range(n)}) == 1


def test_near_mask_with_work_arrays_is_the_plain_expression():
    rng = np.random.default_rng(6)
    uid, C, ts, fz, *_, R = _tables(rng, 5, 40, 3, 12)
    w = Work(ts.shape)
    k1, a1 = near_mask(12, R, C, ts, fz, 0.4, 2.0, w)
    k0, a0 = near_mask(12, R, C, ts, fz, 0.4, 2.0)
    assert np.array_equal(k0, k1) and np.array_equal(a0, a1) and 0 < k0.sum() < k0.size
    plain = np.linalg.norm(C - R[:, None], axis=2) - 0.4 * np.maximum(12 - np.maximum(ts, fz), 0) <= 2.4
    assert np.array_equal(plain, k0)


def _msg(s, t, r, relay=(), frozen=-1, side=None, events=()):
    from setsynth.runtime.messages import Message
    return Message(s, t, np.zeros(4), np.asarray(r, float), "grid", -1, 0, -1, 1, np.array([0, 1.0]),
                   events=events, relay=relay, frozen=frozen, side=side)


def test_merge_inboxes_equals_every_agent_reading_its_own_inbox():
    """Random deliveries (delays: several messages of one sender; relays that disagree at equal
    steps, so that the tie-break — the first in merge order — matters): the team-wide merge writes
    every table as ``Knowledge.read`` of that agent's inbox."""
    rng = np.random.default_rng(7)
    ids = [2, 3, 5, 8, 9, 12]
    L = len(ids)
    starts = {u: rng.uniform(0, 10, 2) for u in ids}
    solo = [Knowledge(u, starts) for u in ids]
    team = [Knowledge(u, starts) for u in ids]
    store = Store(ids, np.array([starts[u] for u in ids]))
    for k, kn in enumerate(team):
        kn.attach(store, k)
    sent: dict = {}
    for t in range(60):
        sent[t] = []
        for s in range(L):
            relay = tuple((int(u), rng.uniform(0, 10, 2), int(rng.integers(max(-1, t - 3), t)),
                           int(rng.integers(-1, 3)),
                           None if rng.random() < 0.5 else (rng.normal(size=2), float(rng.normal()), t + 5))
                          for u in rng.choice(ids, int(rng.integers(0, 5)), replace=False))
            side = None if rng.random() < 0.6 else (rng.normal(size=2), float(rng.normal()), t + 3)
            ev = (("detect", int(rng.integers(0, 3))),) if rng.random() < 0.2 else ()
            sent[t].append(_msg(ids[s], t, rng.uniform(0, 10, 2), relay, int(rng.integers(-1, t + 2)), side, ev))
        due = [(r, s, ts) for ts in range(max(0, t - 2), t) for s in range(L) for r in range(L)
               if r != s and rng.random() < 0.3]
        due.sort()
        merge_inboxes(store, team, *deliveries(due, sent))
        for k in range(L):
            solo[k].read([sent[ts][s] for r, s, ts in due if r == k])
        for a, b in zip(solo, team):
            x, y = a.logical(), b.logical()            # the dense tables (the compact columns may differ)
            for f in Store.FIELDS:
                assert (x[f] == y[f]).all() if f == "lm" else np.array_equal(x[f], y[f]), f
            assert a.detected == b.detected and a.log == b.log


def test_the_batched_path_uses_the_passes_and_the_agent_path_does_not(reference, monkeypatch):
    """The bit-identity tests would pass trivially if the batched path fell back to the agents' own
    work: on the batched path no agent computes its rows, evidence or relay block itself."""
    from setsynth.runtime import agent, batch, knowledge
    calls = {"agent": 0, "before": 0, "after": 0}

    def count(name, f):
        def g(*a, **k):
            calls[name] += 1
            return f(*a, **k)
        return g
    monkeypatch.setattr(agent, "rows_pass", count("agent", agent.rows_pass))
    monkeypatch.setattr(agent.Agent, "_evidence", lambda *a: pytest.fail("agent's own evidence on the batched path"))
    monkeypatch.setattr(knowledge.Knowledge, "relay", lambda *a: pytest.fail("agent's own relay on the batched path"))
    monkeypatch.setattr(batch.Step, "before", count("before", batch.Step.before))
    monkeypatch.setattr(batch.Step, "after", count("after", batch.Step.after))
    run = simulate(reference.scenario, reference, steps=6)
    assert calls == {"agent": 0, "before": 6, "after": 6} and len(run.safety)


def test_batched_path_is_identical_on_the_whole_reference_mission(reference):
    """Obstacles, the queue, the platoon through the corridor and the last leg (side promises)."""
    from test_scale import _same
    a = simulate(reference.scenario, reference, batched=True)
    b = simulate(reference.scenario, reference, batched=False)
    _same(a, b)
    kinds = {e[2] for e in a.events}
    assert a.ok and {"aggregate", "disaggregate"} <= kinds


def test_batched_path_is_identical_on_a_heterogeneous_mission(reference, tmp_path):
    """The mixed team (two types): the rows, evidence and relay passes are not used (per-type
    shapes and δ), the batched inbox merge is; both paths give the same run."""
    from conftest import DATA
    from setsynth.family_types import Families
    from setsynth.pipeline import build_type
    from setsynth.scenario import load_scenario
    from setsynth.store import read_families, write_families
    sc = load_scenario(DATA / "mixed.yaml")
    out = tmp_path / "mixed.h5"
    write_families(out, Families(sc, reference.corridors, reference.grid, out, False, {},
                                 {"heavy": build_type(sc, "heavy")}))
    fams = read_families(out, expect_offline_sha=sc.offline_sha256())
    from test_scale import _same
    a = simulate(fams.scenario, fams, steps=150, delay=1, drop=0.1, batched=True)
    b = simulate(fams.scenario, fams, steps=150, delay=1, drop=0.1, batched=False)
    _same(a, b)
    assert len(a.safety) and len(set(a.protocol["uav_types"])) == 2


def test_evidence_step_from_flat_arrays_writes_the_rows_of_the_records():
    from setsynth.runtime.safety import Evidence
    rng = np.random.default_rng(8)
    sh = _shape(2)
    ids = [2, 3, 5, 7, 11, 13, 17]
    starts = {u: rng.uniform(0, 12, 2) for u in ids}
    a, b = Evidence(ids, starts, sh, 6.0), Evidence(ids, starts, sh, 6.0)
    for t in range(20):
        P = rng.uniform(0, 12, size=(len(ids), 2))
        recs, A, fid, fb, fa = [], [], [], [], []
        for k in range(len(ids)):
            o = rng.choice([u for u in ids if u != ids[k]], int(rng.integers(0, 5)), replace=False)
            bd, ag = np.round(rng.uniform(0, 3, len(o)), 1), rng.integers(0, 4, len(o))
            act = "hold" if rng.random() < 0.3 else "governor"
            recs.append({"action": act, "ids": np.asarray(o, int), "bound": bd, "ages": ag})
            A += [k] * len(o)
            fid += list(o)
            fb += list(bd)
            fa += list(ag)
        a.step(t, P, recs)
        b.step(t, P, [{"action": r["action"]} for r in recs], (np.array(A, int), np.array(fid, int),
                                                               np.array(fb), np.array(fa, int)))
        assert np.array_equal(a.table(), b.table())
    assert len(a.table())


def test_batched_path_is_identical_on_a_3d_mission(tmp_path):
    """d = 3 (26 candidate directions, the tube's 3-D hull): both paths, with delays and losses."""
    from test_scale import _same

    from conftest import DATA
    from setsynth.pipeline import build
    fams = build(DATA / "window3d.yaml", tmp_path / "w3.h5", progress=None)
    a = simulate(fams.scenario, fams, steps=120, delay=1, drop=0.2, batched=True)
    b = simulate(fams.scenario, fams, steps=120, delay=1, drop=0.2, batched=False)
    _same(a, b)
    assert fams.scenario.model.dim == 3 and len(a.safety)


def test_first_max_per_key_equals_the_three_key_sort():
    from setsynth.runtime.safety import _first_max_per_key
    rng = np.random.default_rng(9)
    for _ in range(200):
        E = int(rng.integers(0, 40))
        key, val = rng.integers(0, 8, E), np.round(rng.uniform(0, 2, E), 1)      # many ties
        o = np.lexsort((np.arange(E), -val, key))
        first = np.ones(E, bool)
        first[1:] = key[o][1:] != key[o][:-1]
        assert _first_max_per_key(key, val).tolist() == o[first].tolist()


def test_run_records_its_qp_paths_and_its_path(reference, tmp_path, monkeypatch):
    """``protocol["qp_paths"]``: the QP solve paths of this run only (smallqp's counter is
    process-wide: a second identical run records the same counts, not twice them); every solve that
    went to DAQP is one of its paths; the run file keeps them and the path taken."""
    from setsynth.runtime import dmpc, smallqp
    from setsynth.runtime.runfile import read_run
    calls = []

    def counted(f):
        def g(*a, **k):
            calls.append(1)
            return f(*a, **k)
        return g
    monkeypatch.setattr(smallqp, "daqp_solve", counted(smallqp.daqp_solve))
    monkeypatch.setattr(dmpc, "daqp_solve", counted(dmpc.daqp_solve))
    a = simulate(reference.scenario, reference, steps=30)
    n = len(calls)
    b = simulate(reference.scenario, reference, steps=30, batched=False)
    qa, qb = a.protocol["qp_paths"], b.protocol["qp_paths"]
    assert qa == qb and qa.get("daqp", 0) > 0
    assert qa.get("daqp", 0) + qa.get("daqp_infeasible", 0) + qa.get("fallback", 0) == n
    assert (a.protocol["path"], b.protocol["path"]) == ("batched", "agent")
    a.write(tmp_path / "a.h5")
    p = read_run(tmp_path / "a.h5")["protocol"]
    assert p["qp_paths"] == qa and p["path"] == "batched"


def test_isclose_and_width_shortcuts_give_the_same_bits():
    """``separation.isclose`` is ``np.isclose`` on finite arrays (also at its threshold), and
    ``Shape.width`` gives the same bits by one broadcast product (few rows) as vertex by vertex
    (many rows): each projection is the same index-order sum, max and min are exact."""
    from setsynth.runtime.separation import isclose as _isclose
    rng = np.random.default_rng(5)
    b = rng.normal(size=(400, 3))
    a = b + rng.normal(size=b.shape) * np.abs(b) * rng.choice([1e-4, 1e-5, 1e-6, 0.0], size=b.shape)
    b[:6], a[:6] = 0.0, np.array([1e-8, -1e-8, 1e-8, 2e-8, -2e-8, 0.0])[:, None]   # at the threshold (b = 0)
    assert np.array_equal(_isclose(a, b), np.isclose(a, b)) and 0 < _isclose(a, b).sum() < a.size
    for d in (2, 3):
        sh = _shape(d)
        N = rng.normal(size=(5000, d))                               # the vertex-by-vertex branch
        N /= np.linalg.norm(N, axis=1, keepdims=True)
        whole = sh.width(N)
        few = np.concatenate([sh.width(N[i:i + 7]) for i in range(0, 70, 7)])   # the broadcast branch
        assert np.array_equal(whole[:70], few)
        loop = [max(float(rowdot(n, v)) for v in sh.hull_vertices) - min(float(rowdot(n, v)) for v in sh.hull_vertices)
                for n in N[:70]]
        assert np.array_equal(few, np.array(loop))


def test_pack_blocks_equals_every_message_packing_its_own():
    """``messages.pack_blocks`` (the post-step pass) caches on every message the block ``_block``
    computes for it alone: own entry (hold and side promises), then its relayed rows."""
    from setsynth.runtime.messages import Message, Relay, pack_blocks
    rng = np.random.default_rng(8)
    for d in (2, 3):
        lens = [0, 3, 1, 16, 0, 2]
        M = rng.normal(size=(sum(lens), 5 + 2 * d))
        off = np.concatenate([[0], np.cumsum(lens)])

        def msgs(d, M, off, n):
            return [Message(sender=k + 1, t=7, x=np.zeros(2 * d), ref=np.full(d, 0.5 + k) + 0.1 * np.arange(d),
                            mode="grid", corridor=-1, chain=0, j=-1, level=1, heading=np.eye(d)[1],
                            relay=Relay(M[off[k]:off[k + 1]]), frozen=(-1, 9)[k % 2],
                            side=None if k % 3 else (np.eye(d)[0], -1.5 + k, 20 + k))
                    for k in range(n)]
        a, b = msgs(d, M, off, len(lens)), msgs(d, M, off, len(lens))
        pack_blocks(a, M, off)
        for x, y in zip(a, b):
            assert np.array_equal(x.__dict__["_block"], type(y)._block.func(y)), x.sender


def test_run_file_integers_widen_instead_of_wrapping():
    """The run file's integer fields keep their CONTRACT.md type when every value fits and take the
    next wider one otherwise (a chain position of 200 in an int8 field was stored as −56)."""
    from setsynth.runtime.simulator import fit
    small = np.array([[0, 1, 127], [-1, 5, 3]])
    assert fit(small, np.int8).dtype == np.int8 and np.array_equal(fit(small, np.int8), small)
    big = np.array([[0, 200], [-1, 3]])
    out = fit(big, np.int8)
    assert out.dtype == np.int16 and np.array_equal(out, big)
    assert fit(np.array([40000]), np.int16).dtype == np.int32
    assert fit(np.array([-129]), np.int8).dtype == np.int16
    assert fit(np.zeros((0, 3), int), np.int8).dtype == np.int8


def test_store_refuses_a_team_whose_cells_overflow_int32():
    from setsynth.runtime.knowledge import Store
    with pytest.raises(ValueError, match="int32"):
        Store(np.arange(1, 46343), np.zeros((46342, 2)))     # 46 342 · 46 341 >= 2³¹ cells
