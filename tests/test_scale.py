"""Scale (issue 9): the batched path, the vectorised merges and their sequential oracles."""
from __future__ import annotations

import numpy as np
import pytest

from setsynth.runtime import simulate


def _same(a, b):
    assert np.array_equal(a.state, b.state)
    assert np.array_equal(a.reference, b.reference)
    assert np.array_equal(a.input, b.input)
    assert np.array_equal(a.safety, b.safety)
    assert a.events == b.events
    assert np.array_equal(a.action, b.action) and np.array_equal(a.mode, b.mode)


# ------------------------------------------------------------------ batched == agent by agent
def test_batched_path_is_identical_to_agent_by_agent(reference):
    """Delays, losses and a shuffled order: the batched inbox merge changes no bit of the run."""
    sc = reference.scenario
    a = simulate(sc, reference, seed=3, steps=160, delay=1, drop=0.2, batched=True)
    b = simulate(sc, reference, seed=3, steps=160, delay=1, drop=0.2, batched=False)
    _same(a, b)
    order = list(np.random.default_rng(4).permutation(sorted(sc.team.start)))
    c = simulate(sc, reference, seed=3, steps=160, delay=1, drop=0.2, batched=True, order=order)
    _same(a, c)
    assert len(a.events) and len(a.safety)


def test_batched_path_is_identical_on_a_big_team_with_relays(tmp_path):
    """30 UAVs in one relay radius: relay windows are full (RELAY_MAX), deliveries many."""
    from setsynth.generate import grid_scenario
    from setsynth.pipeline import build
    from setsynth.runtime.knowledge import RELAY_MAX
    p = tmp_path / "g30.yaml"
    p.write_text(grid_scenario(30, 5, corridor=False, steps=12))
    fams = build(p, tmp_path / "f.h5", progress=None)
    a = simulate(fams.scenario, fams, steps=12, delay=2, drop=0.1, batched=True)
    b = simulate(fams.scenario, fams, steps=12, delay=2, drop=0.1, batched=False)
    _same(a, b)
    assert 29 > RELAY_MAX


# ------------------------------------------------------------------ the freshest-wins merge
def _sequential_read(know_ts, entries):
    """The merge as it was written before issue 9: entry by entry, a strictly fresher one replaces."""
    ts = know_ts.copy()
    win = {}
    for i, (k, t) in enumerate(entries):
        if t > ts[k]:
            ts[k] = t
            win[k] = i
    return ts, win


def test_freshest_equals_the_sequential_merge():
    from setsynth.runtime.knowledge import freshest
    rng = np.random.default_rng(0)
    for _ in range(300):
        K = int(rng.integers(1, 8))
        cur = rng.integers(-1, 5, K)
        E = int(rng.integers(0, 30))
        key = rng.integers(0, K, E)
        ts = rng.integers(-1, 7, E)
        ts_seq, win = _sequential_read(cur, list(zip(key.tolist(), ts.tolist())))
        sel = freshest(key, ts, cur)
        assert sorted(sel.tolist()) == sorted(win.values())
        got = cur.copy()
        got[key[sel]] = ts[sel]
        assert np.array_equal(got, ts_seq)


def _msg(s, t, r, relay=(), frozen=-1, side=None, events=()):
    from setsynth.runtime.messages import Message
    return Message(s, t, np.zeros(4), np.asarray(r, float), "grid", -1, 0, -1, 1, np.array([0, 1.0]),
                   events=events, relay=relay, frozen=frozen, side=side)


def test_knowledge_read_matches_an_entry_by_entry_merge():
    """Random inboxes with relays, promises and sides: the table equals the one-by-one merge."""
    from setsynth.runtime.knowledge import Knowledge
    rng = np.random.default_rng(1)
    ids = list(range(1, 8))
    starts = {u: rng.uniform(0, 10, 2) for u in ids}
    k = Knowledge(3, starts)
    ref = {u: (starts[u].copy(), -1, -1, None) for u in ids if u != 3}
    for step in range(40):
        inbox = []
        for _ in range(int(rng.integers(0, 6))):
            s = int(rng.choice([u for u in ids if u != 3]))
            t = int(rng.integers(max(0, step - 4), step + 1))
            relay = tuple((int(u), rng.uniform(0, 10, 2), int(rng.integers(-1, step + 1)), int(rng.integers(-1, 3)),
                           None if rng.random() < 0.5 else (rng.normal(size=2), float(rng.normal()), step + 5))
                          for u in rng.choice(ids, int(rng.integers(0, 4)), replace=False))
            side = None if rng.random() < 0.5 else (rng.normal(size=2), float(rng.normal()), step + 3)
            inbox.append(_msg(s, t, rng.uniform(0, 10, 2), relay, int(rng.integers(-1, step + 2)), side))
        k.read(inbox)
        for m in sorted(inbox, key=lambda m: (m.sender, m.t)):
            for uid, r, ts, fz, sd in ((m.sender, m.ref, m.t, m.frozen, m.side),) + tuple(m.relay):
                if uid != 3 and ts > ref[uid][1]:
                    ref[uid] = (np.asarray(r, float), ts, fz, sd)
        D = k.logical()                                    # the dense table (compact storage, issue 9)
        for row, u in enumerate(k.ids.tolist()):
            c, ts, fz, sd = ref[u]
            assert np.array_equal(D["C"][row], c) and D["ts"][row] == ts and D["fz"][row] == fz
            if sd is None:
                assert D["su"][row] == -1
            else:
                assert D["su"][row] == sd[2] and np.array_equal(D["sa"][row], sd[0]) and D["sb"][row] == sd[1]


def test_events_are_applied_once_and_a_late_old_log_changes_nothing():
    from setsynth.runtime.knowledge import Knowledge
    k = Knowledge(1, {1: np.zeros(2), 2: np.ones(2), 3: np.full(2, 3.0)})
    log = (("detect", 0), ("aggregate", 0, 1, 2), ("aggregate", 0, 2, 3))
    k.read([_msg(2, 5, [1, 1], events=log[:2])])
    assert k.detected == {0} and k.aggregated == {0: {2: 1}} and k.logical()["sn"][0] == 2
    k.read([_msg(2, 7, [1, 1], events=log), _msg(2, 4, [1, 1], events=log[:1])])   # a late, shorter log
    assert k.aggregated == {0: {2: 1, 3: 2}} and k.logical()["sn"][0] == 3
    assert k.events() == log
    k.read([_msg(3, 8, [3, 3], events=(log[2], log[0]))])    # another order: nothing new to learn
    assert k.events() == log and k.logical()["sn"][1] == 2


def test_relays_are_bounded_and_every_eligible_entry_goes_out():
    from setsynth.runtime.knowledge import RELAY_MAX, Knowledge
    n = 3 * RELAY_MAX + 5
    starts = {u: np.array([float(u), 0.0]) for u in range(1, n + 2)}
    k = Knowledge(1, starts)
    for c in [k.col(u) for u in k.ids.tolist()]:           # all fresh (explicit first: a table may grow)
        k.ts[c] = 10
    seen = set()
    rounds = -(-n // RELAY_MAX)
    for t in range(10, 10 + rounds):
        rl = k.relay(t, np.zeros(2), 1e9, 100)
        assert len(rl) == RELAY_MAX and len(set(rl.uid.tolist())) == RELAY_MAX
        seen |= set(rl.uid.tolist())
    assert seen == set(range(2, n + 2))
    assert len(k.relay(10, np.zeros(2), 5.5, 100)) == 4      # fewer eligible (UAVs 2-5) than the bound: all


# ------------------------------------------------------------------ network, evidence, metrics
def test_network_due_is_sorted_and_matches_the_inboxes():
    from setsynth.runtime.network import Network
    rng = np.random.default_rng(2)
    P = rng.uniform(0, 20, size=(12, 2))
    a = Network(list(range(12)), 9.0, drop=0.2, delay=2, rng=np.random.default_rng(7))
    b = Network(list(range(12)), 9.0, drop=0.2, delay=2, rng=np.random.default_rng(7))
    for t in range(8):
        out = [("m", k, t) for k in range(12)]
        a.send(t, P, out)
        b.send(t, P, out)
        R, S, TS = a.due(t + 1)
        M = a.messages(S, TS)
        assert np.all(np.diff(R * 10 ** 6 + S * 10 ** 3 + TS) > 0)
        assert all(m == ("m", s, ts) for m, s, ts in zip(M, S.tolist(), TS.tolist()))
        box = b.inboxes(t + 1)
        assert {r: sorted(v) for r, v in box.items()} == \
            {r: sorted(M[R == r].tolist()) for r in np.unique(R).tolist()}


def _evidence_oracle(ids, last, t, P, records, radius):
    """The /safety rows as written before issue 9 (dicts, pair by pair)."""
    from scipy.spatial import cKDTree
    rowof = {u: k for k, u in enumerate(ids)}
    cert, moved, rows = {}, set(), []
    for k, rec in enumerate(records):
        if rec.get("action") == "hold":
            continue
        moved.add(k)
        for o, b, a in zip(rec["ids"].tolist(), rec["bound"].tolist(), rec["ages"].tolist()):
            key = tuple(sorted((k, rowof[o])))
            if key not in cert or b > cert[key][0]:
                cert[key] = (b, ids[k], a)
    last.update(cert)
    for a, b in cKDTree(P).query_pairs(radius, output_type="ndarray").tolist():
        key = (min(a, b), max(a, b))
        if key in cert:
            v = cert[key]
        elif a in moved or b in moved:
            v = (-np.inf, -1, -1)
            last[key] = v
        else:
            bd, _, age = last.get(key, (-np.inf, -1, -1))
            v = (bd, 0, age)
        rows.append((t, ids[key[0]], ids[key[1]]) + tuple(v))
    return sorted(rows)


def test_vectorised_evidence_equals_the_pair_by_pair_rows():
    from setsynth.runtime.safety import Evidence
    from setsynth.runtime.separation import Shape
    rng = np.random.default_rng(3)
    sh = Shape(np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]]))
    ids = [2, 3, 5, 7, 11, 13, 17, 19]
    starts = {u: rng.uniform(0, 12, 2) for u in ids}
    from setsynth.runtime.network import Network
    ev = Evidence(ids, starts, sh, 6.0)
    ev2, net = Evidence(ids, starts, sh, 6.0), Network(ids, 6.0)    # the simulator's shared query
    last = dict(ev.last)
    for t in range(25):
        P = rng.uniform(0, 12, size=(len(ids), 2))
        recs = []
        for k in range(len(ids)):
            if rng.random() < 0.3:
                recs.append({"action": "hold"})
                continue
            o = rng.choice([u for u in ids if u != ids[k]], int(rng.integers(0, 5)), replace=False)
            recs.append({"action": "governor", "ids": np.asarray(o, int),
                         "bound": np.round(rng.uniform(0, 3, len(o)), 1), "ages": rng.integers(0, 4, len(o))})
        want = _evidence_oracle(ids, last, t, P, recs, 6.0)
        n0 = sum(len(r) for r in ev.rows)
        ev.step(t, P, recs)
        ev2.step(t, P, recs, pairs=net.near_pairs(P))
        got = sorted(tuple(r) for r in ev.table()[n0:].tolist())
        assert got == want
        assert np.array_equal(ev.table(), ev2.table())


def test_min_pairwise_distance_equals_all_pairs():
    from setsynth.runtime.metrics import min_pairwise_distance
    rng = np.random.default_rng(4)
    P = rng.uniform(0, 5, size=(6, 30, 2))
    D = np.linalg.norm(P[:, :, None] - P[:, None, :], axis=3) + np.eye(30) * 1e9
    assert min_pairwise_distance(P) == pytest.approx(D.min(), rel=0, abs=1e-12)
    assert min_pairwise_distance(P[:, :1]) == np.inf


# ------------------------------------------------------------------ big runs, checked from the run file alone
def check_big_run_safety(path, sc, *, alpha_min=None, comm_radius=None):
    """What an outside check confirms from a big run file, in O(T L log L) (k-d trees, no L² array):
    no pair below α_min at any logged step; the tube p(t+1) ∈ r(t) + PΞ_0; every /safety bound
    >= α_min and <= the realised distance at t+1; every pair within communication range at every
    step t has a /safety row. Returns the smallest pairwise distance."""
    import h5py
    from scipy.spatial import ConvexHull, cKDTree
    with h5py.File(path, "r") as f:
        X = f["uav/state"][()]
        R = f["uav/reference"][()]
        sf = f["safety"][()]
        V = f["protocol/tube_vertices"][()]
        ids = np.asarray(f["uav"].attrs["ids"])
    amin = sc.alpha_min if alpha_min is None else alpha_min
    rc = sc.comm_radius if comm_radius is None else comm_radius
    d = sc.model.dim
    P = X[:, :, :d]
    T, L = P.shape[:2]
    dmin = min(float(cKDTree(p).query(p, k=2)[0][:, 1].min()) for p in P)
    assert dmin >= amin, dmin
    E = ConvexHull(V).equations
    off = (P[1:] - R[1:]).reshape(-1, d)
    assert np.max(off @ E[:, :d].T + E[:, d]) <= 1e-7
    assert len(sf) and np.all(sf["bound"] >= amin), sf["bound"].min()
    row = np.full(int(ids.max()) + 1, -1)
    row[ids] = np.arange(L)
    ok = sf["t"] + 1 < T
    a, b = row[sf["uav_i"][ok]], row[sf["uav_j"][ok]]
    real = np.linalg.norm(P[sf["t"][ok] + 1, a] - P[sf["t"][ok] + 1, b], axis=1)
    assert np.all(real >= sf["bound"][ok] - 1e-9), np.min(real - sf["bound"][ok])
    have = set(zip(sf["t"].tolist(), np.minimum(row[sf["uav_i"]], row[sf["uav_j"]]).tolist(),
                   np.maximum(row[sf["uav_i"]], row[sf["uav_j"]]).tolist()))
    for t in range(T - 1):
        for i, j in cKDTree(P[t]).query_pairs(rc, output_type="ndarray").tolist():
            assert (t, min(i, j), max(i, j)) in have, (t, ids[i], ids[j])
    return dmin


@pytest.mark.slow
def test_a_generated_1000_uav_team_flies_40_steps_apart(tmp_path):
    """`setsynth scenario grid --uavs 1000` from outside, flown 40 steps by `setsynth run`; the run file
    is checked with code written apart from the runtime (k-d trees)."""
    import subprocess
    import sys

    from setsynth.scenario import load_scenario
    exe = [sys.executable, "-m", "setsynth.cli.main"]
    y = tmp_path / "g1000.yaml"
    r = subprocess.run(exe + ["scenario", "grid", "--uavs", "1000", "--width", "32", "--no-corridor", "--steps", "40",
                              "-o", str(y)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "g1000.run.h5"
    r = subprocess.run(exe + ["run", str(y), "-o", str(out)], capture_output=True, text=True)
    assert r.returncode in (0, 1), r.stderr                 # 1: not complete (40 steps), never 2
    sc = load_scenario(y)
    import h5py
    with h5py.File(out, "r") as f:
        assert f["uav/state"].shape[:2] == (41, 1000)
        assert bool(f["metrics"].attrs["safe"])
    check_big_run_safety(out, sc)


def test_the_big_run_check_passes_a_run_and_catches_a_missing_row(tmp_path):
    import h5py

    from setsynth.generate import grid_scenario
    from setsynth.pipeline import build
    p = tmp_path / "g12.yaml"
    p.write_text(grid_scenario(12, 4, corridor=False, steps=8))
    fams = build(p, tmp_path / "f.h5", progress=None)
    out = tmp_path / "g12.run.h5"
    simulate(fams.scenario, fams, output=out)
    assert check_big_run_safety(out, fams.scenario) >= fams.scenario.alpha_min
    with pytest.raises(AssertionError):                      # a larger α_min than the run's distances
        check_big_run_safety(out, fams.scenario, alpha_min=10.0)
    with h5py.File(out, "r+") as f:                           # one /safety row dropped
        sf = f["safety"][()]
        del f["safety"]
        f["safety"] = np.delete(sf, len(sf) // 2)
    with pytest.raises(AssertionError):
        check_big_run_safety(out, fams.scenario)


def test_two_locked_uavs_side_by_side_the_larger_id_yields(reference):
    """Two UAVs 1.70 m apart across their direction of travel (σ + α_min: neither can move while the
    other's disk has age 1): the one of larger id promises to hold, the other does not (issue 9)."""
    from setsynth.runtime.agent import Agent
    from setsynth.runtime.families import load_runtime_families
    from setsynth.runtime.team import Team
    sc = reference.scenario
    cor, grid, _ = load_runtime_families(reference.path, sc)
    team = Team(sc, cor, grid)
    gap = float(team.shape.width(np.array([[1.0, 0.0]]))[0]) + team.alpha_min      # σ(e_x) + α_min
    p2, p3 = np.array([-5.0, -40.0]), np.array([-5.0 + gap, -40.0])      # open ground behind the corridor
    target = np.array([-5.0 + gap / 2, -28.0])               # straight ahead of both: neither is "in front"
    frozen = {}
    for me, p, other, q in ((2, p2, 3, p3), (3, p3, 2, p2)):
        a = Agent(me, team, np.concatenate([p, np.zeros(2)]))
        a.t = 50
        for u in a.know.ids.tolist():                        # every other UAV explicit (compact table)
            a.know.col(u)
        k = a.know.col(other)
        a.know.C[k], a.know.ts[k] = q, 49
        a.know.C[a.know.ts < 49] += 1e3                      # the other UAVs far away
        rows, disks = a._rows()
        assert other in disks[0].tolist()
        r = team.governor.move(np.concatenate([p, np.zeros(2)]), a.r, target, a._free_options(), rows)
        assert r is None                                     # locked: no certified move
        a._maybe_yield(disks, target)
        frozen[me] = a.frozen
    assert frozen[2] == -1 and frozen[3] > 50


def test_queue_snake_folds_inside_the_arena_with_neighbouring_slots(tmp_path, reference):
    """100 UAVs: slots distinct, queue_spacing apart, inside the references' box, each slot next to
    the one before (the queue moves up one slot at a time); 5 UAVs: the straight lane of before."""
    from conftest import DATA
    from setsynth.pipeline import build
    from setsynth.runtime.families import load_runtime_families
    from setsynth.runtime.modes import queue_snake, snake_position, straight_queue
    from setsynth.runtime.team import Team
    fams = build(DATA / "team100.yaml", tmp_path / "f.h5", progress=None)
    for f, n, straight in ((fams, 100, False), (reference, 5, True)):
        sc = f.scenario
        cor, grid, _ = load_runtime_families(f.path, sc)
        T = Team(sc, cor, grid)
        S = queue_snake(T, 0)
        xin = cor[0].entrance[:2]
        assert len(S) == n and np.array_equal(S[0], xin) and straight_queue(S, xin) == straight
        D = np.linalg.norm(S[:, None] - S[None], axis=2) + np.eye(n) * 1e9
        assert D.min() >= T.queue_spacing - 1e-9
        step = np.linalg.norm(np.diff(S, axis=0), axis=1)
        assert np.allclose(step, T.queue_spacing)
        lo = T.model.arena_lo + T.shape.support(-np.eye(2))
        hi = T.model.arena_hi - T.shape.support(np.eye(2))
        assert np.all(S >= lo) and np.all(S <= hi)
        assert np.allclose(snake_position(S, S), np.arange(n))
        if not straight:
            assert np.max(np.linalg.norm(S - xin, axis=1)) < 40.0      # folded, not 100 slots long


def test_pair_constants_from_the_type_table_equal_the_per_uav_lookups():
    """``Team.pair_constants`` (one id -> type table for the team, then array look-ups) gives what
    looking every other UAV's type up one by one gives: δ_j, radius_j, and the groups by type in
    ``str`` order with the same pair shapes; an id outside the team flies the top level."""
    import types as _t

    from setsynth.runtime.team import Team
    rng = np.random.default_rng(0)
    names = [None, "Heavy", "a", "light"]
    typ = {u: names[1 + int(rng.integers(3))] for u in range(1, 40) if u % 7}   # gaps; no top-level UAV
    kinds = {n: _t.SimpleNamespace(delta=0.1 + q, shape=_t.SimpleNamespace(radius=0.5 + 2 * q))
             for q, n in enumerate(names)}
    shapes: dict = {}
    fake = _t.SimpleNamespace(sc=_t.SimpleNamespace(team=_t.SimpleNamespace(start=typ), type_of=typ.get), kinds=kinds)
    fake.type_of = typ.get
    fake.pair_shape = lambda a, b: shapes.setdefault(tuple(sorted((a, b), key=str)), object())
    fake._type_codes = _t.MethodType(Team._type_codes, fake)
    for u in list(typ)[:8]:
        others = [j for j in sorted(typ) if j != u]
        for ids in (others, others[::-1] + [97]):
            delta, radius, groups = Team.pair_constants(fake, u, ids)
            tj = [typ.get(j) for j in ids]
            assert delta.tolist() == [kinds[t].delta for t in tj]
            assert radius.tolist() == [kinds[t].shape.radius for t in tj]
            want = sorted(set(tj), key=str)
            assert [g[1] for g in groups] == [kinds[t].delta for t in want]
            for (sh, _, mask), t in zip(groups, want):
                assert sh is fake.pair_shape(typ.get(u), t) and mask.tolist() == [x == t for x in tj]


def test_min_pairwise_distance_small_teams_equal_the_kdtree():
    """The all-pairs branch (L <= 32) gives the k-d tree's number bit for bit (2-D and 3-D, scales
    from mm to km, blocks of steps)."""
    from scipy.spatial import cKDTree

    from setsynth.runtime.metrics import min_pairwise_distance
    rng = np.random.default_rng(11)
    for T, L, d in [(623, 5, 2), (50, 9, 3), (3, 32, 2), (1, 2, 2), (400, 17, 3)]:
        for scale in (1e-3, 1.0, 1e3):
            P = rng.normal(size=(T, L, d)) * scale
            want = float(min(cKDTree(p).query(p, k=2)[0][:, 1].min() for p in P))
            assert min_pairwise_distance(P) == want
