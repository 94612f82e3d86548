"""The coordination protocol (docs/method.md §7): simultaneous steps, the message layer, the
certified rows, and an independent check of the evidence a run file carries."""
import h5py
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from setsynth.runtime import simulate


# ------------------------------------------------------------------ an outside check of a run file
def uav_tubes(f):
    """Every UAV's tube vertices (positions), from a run file: its type's
    (``/protocol/types/<TYPE>/tube_vertices``, ``/uav@types``) or the team's."""
    L = len(f["uav"].attrs["ids"])
    V = f["protocol/tube_vertices"][()]
    if "types" not in f["uav"].attrs:
        return [V] * L
    top = f["protocol/top_tube_vertices"][()]
    return [top if not t else f[f"protocol/types/{t}/tube_vertices"][()] for t in f["uav"].attrs["types"]]


def _hull_distance(Q, H):
    """Signed distance of points Q (k, 2) to the convex polygon with vertices H (counter-clockwise):
    > 0 outside (Euclidean distance), <= 0 inside."""
    E = np.roll(H, -1, axis=0) - H
    t = np.clip(np.einsum("kvd,vd->kv", Q[:, None, :] - H[None], E) / np.sum(E * E, axis=1), 0, 1)
    seg = np.linalg.norm(Q[:, None, :] - (H[None] + t[..., None] * E[None]), axis=2).min(axis=1)
    cross = E[None, :, 0] * (Q[:, None, 1] - H[None, :, 1]) - E[None, :, 1] * (Q[:, None, 0] - H[None, :, 0])
    return np.where(np.all(cross >= 0, axis=1), -seg, seg)


def bound_excess(path):
    """max over /safety rows of (bound − the true distance between the two tubes r_i(t) + PΞ_0^i and
    r_j(t) + PΞ_0^j): <= 0 for honest bounds (a bound is a lower bound on the distance of any two
    points of the tubes); 2-D only, computed apart from the runtime (Minkowski differences)."""
    with h5py.File(path, "r") as f:
        R = f["uav/reference"][()]
        sf = f["safety"][()]
        ids = list(f["uav"].attrs["ids"])
        tubes = uav_tubes(f)
    row = {u: k for k, u in enumerate(ids)}
    sf = sf[sf["t"] + 1 < len(R)]
    a = np.array([row[u] for u in sf["uav_i"]])
    b = np.array([row[u] for u in sf["uav_j"]])
    worst = -np.inf
    keys = {}
    for k, (i, j) in enumerate(zip(a, b)):
        keys.setdefault((id(tubes[i]), id(tubes[j])), []).append(k)
    for rows in keys.values():
        rows = np.array(rows)
        Vi, Vj = tubes[a[rows[0]]], tubes[b[rows[0]]]
        M = (Vi[:, None, :] - Vj[None, :, :]).reshape(-1, 2)
        H = M[ConvexHull(M).vertices]                               # counter-clockwise
        D = R[sf["t"][rows] + 1, a[rows]] - R[sf["t"][rows] + 1, b[rows]]
        dist = _hull_distance(-D, H)                                # origin to D + H
        worst = max(worst, float(np.max(sf["bound"][rows] - dist)))
    return worst


def check_run_file(path, sc, *, expect_complete=True):
    """Everything an outside check can confirm from the run file alone, with code written apart
    from the runtime: no pair below α_min; every /safety bound >= α_min, <= the realised distance
    at t+1 and (2-D) <= the distance of the two tubes; every UAV's tube p(t+1) ∈ r(t) + PΞ_0^i (its
    type's, heterogeneous teams) and input in its own box; every UAV crossed every corridor; the
    team ends in formation at the goal (leader in B(x_f, 1), followers within 1 m of their slots,
    speeds <= 0.2)."""
    with h5py.File(path, "r") as f:
        X = f["uav/state"][()]
        Uin = f["uav/input"][()]
        R = f["uav/reference"][()]
        sf = f["safety"][()]
        V = f["protocol/tube_vertices"][()]
        tubes = uav_tubes(f)
        spacing = float(f["protocol"].attrs["spacing"])
        level, pre, lat = f["uav/level"][-1], f["uav/predecessor"][-1], f["uav/lateral"][-1]
        heading = f["uav/heading"][-1]
        ev = f["events"][()]
        ids = list(f["uav"].attrs["ids"])
        complete = bool(f["metrics"].attrs["complete"])
    d = sc.model.dim
    P = X[:, :, :d]
    T, L = P.shape[:2]
    D = np.linalg.norm(P[:, :, None] - P[:, None, :], axis=3) + np.eye(L)[None] * 1e9
    assert D.min() >= sc.alpha_min, D.min()
    # no position inside an obstacle (the hull of its points, 2-D or 3-D), touching allowed
    for ob in sc.obstacles:
        Eo = ConvexHull(np.asarray(ob, float)).equations
        depth = -np.min(np.max(P.reshape(-1, d) @ Eo[:, :d].T + Eo[:, d], axis=1))
        assert depth <= 1e-9, ("inside an obstacle", depth)
    # tube: p(t+1) - r(t) inside P Ξ_0^i (hull of the vertices' positions), each UAV its own
    for k in range(L):
        E = ConvexHull(tubes[k]).equations
        off = P[1:, k] - R[1:, k]
        assert np.max(off @ E[:, :d].T + E[:, d]) <= 1e-7, ids[k]
    # inputs: each UAV in its own box (its type's)
    for k, u in enumerate(ids):
        t = sc.type_of(u)
        box = sc.constraints.input_box if t is None else sc.uav_type(t).constraints.input_box
        assert np.max(np.abs(Uin[:, k]) - box) <= 1e-9, u
    if d == 2:
        assert bound_excess(path) <= 1e-9
    # evidence
    assert len(sf) > 0
    assert np.all(sf["bound"] >= sc.alpha_min), sf["bound"].min()
    row = {u: k for k, u in enumerate(ids)}
    ok = sf["t"] + 1 < T
    a = np.array([row[u] for u in sf["uav_i"][ok]])
    b = np.array([row[u] for u in sf["uav_j"][ok]])
    real = np.linalg.norm(P[sf["t"][ok] + 1, a] - P[sf["t"][ok] + 1, b], axis=1)
    assert np.all(real >= sf["bound"][ok] - 1e-9), np.min(real - sf["bound"][ok])
    # every pair within range at every step has a row
    for t in range(0, T - 1, max(1, (T - 1) // 40)):
        inrange = {(ids[i], ids[j]) for i in range(L) for j in range(i + 1, L) if D[t, i, j] <= sc.comm_radius}
        have = {(int(u), int(v)) for u, v in zip(sf["uav_i"][sf["t"] == t], sf["uav_j"][sf["t"] == t])}
        assert inrange <= have, (t, inrange - have)
    if not expect_complete:
        return
    assert complete
    names = {c.name for c in sc.corridors}
    for u in ids:
        agg = {c.decode() for uu, k, c in zip(ev["uav"], ev["kind"], ev["corridor"]) if uu == u and k == b"aggregate"}
        dis = {c.decode() for uu, k, c in zip(ev["uav"], ev["kind"], ev["corridor"])
               if uu == u and k == b"disaggregate"}
        assert agg == names and dis == names, (u, agg, dis)
    xf = X[-1]
    leaders = np.flatnonzero(level == 1)
    assert len(leaders) == 1 and np.linalg.norm(xf[leaders[0]] - sc.team.goal) <= 1.0
    for k in range(L):
        assert np.linalg.norm(xf[k, d:]) <= 0.2
        if level[k] > 1:
            q = row[int(pre[k])]
            h = heading[k]
            right = np.array([h[1], -h[0]]) if d == 2 else np.array([h[1], -h[0], 0.0]) / np.linalg.norm(h[:2])
            slot = xf[q, :d] + spacing * ((lat[k] - lat[q]) * right - (level[k] - level[q]) * h)   # Δlevel 1 or 0
            # clipped to the arena shrunk by the tube (a slot outside the arena cannot be reached)
            slot = np.clip(slot, sc.constraints.arena_lower - V.min(axis=0), sc.constraints.arena_upper - V.max(axis=0))
            assert np.linalg.norm(xf[k, :d] - slot) <= 1.0, (ids[k], xf[k, :d], slot)


# ------------------------------------------------------------------ simultaneity
def test_agent_order_changes_nothing(reference):
    sc = reference.scenario
    a = simulate(sc, reference, seed=3, steps=160, delay=1, drop=0.2)
    rng = np.random.default_rng(0)
    for _ in range(2):
        order = list(rng.permutation(sorted(sc.team.start)))
        b = simulate(sc, reference, seed=3, steps=160, delay=1, drop=0.2, order=order)
        assert np.array_equal(a.state, b.state) and np.array_equal(a.reference, b.reference)
        assert np.array_equal(a.safety, b.safety) and a.events == b.events


def test_network_matches_brute_force_and_delays_are_bounded():
    from setsynth.runtime.network import Network, brute_force_pairs
    rng = np.random.default_rng(5)
    for L in (2, 7, 40):
        P = rng.uniform(0, 30, size=(L, 2))
        net = Network(list(range(L)), 8.0)
        assert np.array_equal(net.pairs(P), brute_force_pairs(P, 8.0))
    net = Network(list(range(5)), 100.0, drop=0.3, delay=3, rng=np.random.default_rng(1))
    P = rng.uniform(0, 10, size=(5, 2))
    sent = 0
    for t in range(30):
        net.send(t, P, [("msg", k, t) for k in range(5)])
        sent += 20
    got = []
    for t in range(40):
        for r, msgs in net.inboxes(t).items():
            for _, s, ts in msgs:
                assert s != r and t - ts in (1, 2, 3, 4)       # in [t+1, t+1+K], never the same step
                got.append(t - ts)
    assert 0.6 * sent < len(got) < 0.8 * sent                # about 30 % lost
    assert set(got) == {1, 2, 3, 4}                          # every admissible delay occurs


def test_knowledge_keeps_the_freshest_reference():
    from setsynth.runtime.knowledge import Knowledge
    from setsynth.runtime.messages import Message
    k = Knowledge(1, {1: np.zeros(2), 2: np.ones(2), 3: np.full(2, 5.0)})
    assert list(k.ages(0)) == [1, 1]

    def msg(s, t, r, relay=()):
        return Message(s, t, np.zeros(4), np.asarray(r, float), "grid", -1, 0, -1, 1, np.array([0, 1.0]),
                       relay=relay)
    k.read([msg(2, 4, [2, 2]), msg(2, 2, [9, 9])])            # out of order: the newer wins
    assert np.allclose(k.reference(2), [2, 2]) and k.ages(6)[0] == 2
    k.read([msg(2, 3, [7, 7], relay=((3, np.array([6.0, 6.0]), 3, -1, None),))])
    assert np.allclose(k.reference(2), [2, 2]) and np.allclose(k.reference(3), [6, 6])


# ------------------------------------------------------------------ the rows (C)
def test_certified_rows_imply_separation_for_every_admissible_other():
    """(C) + (M): any r meeting the rows stays >= α_min (tube to tube) from every reference the
    other UAV may have, i.e. anywhere in its disk, checked on the vertices of the tubes."""
    from setsynth.runtime.separation import Shape, certify_rows
    rng = np.random.default_rng(2)
    V = np.array([[0.6, 0.6], [-0.6, 0.6], [-0.6, -0.6], [0.6, -0.6], [0.3, 0.7]])
    sh = Shape(V)
    amin, delta = 0.5, 0.25
    for _ in range(300):
        r0 = rng.uniform(-3, 3, 2)
        C = rng.uniform(-6, 6, size=(3, 2))
        ages = rng.integers(1, 5, 3)
        G, g, N, Q = certify_rows(sh, r0, C, ages, amin, delta)
        r = r0 + rng.uniform(-2, 2, 2)
        if np.any(G @ r > g):
            continue
        for c, a in zip(C, ages):
            ang = rng.uniform(0, 2 * np.pi, 40)
            others = c + delta * a * np.sqrt(rng.uniform(0, 1, 40))[:, None] * np.c_[np.cos(ang), np.sin(ang)]
            for rj in others:
                # the distance between the tubes r + conv V and rj + conv V is the distance of the
                # origin to their Minkowski difference (a polygon): exact, not via support functions
                Dv = ((r + V)[:, None, :] - (rj + V)[None, :, :]).reshape(-1, 2)
                hh = ConvexHull(Dv)
                inside = np.all(hh.equations[:, 2] <= 0)
                dist = -1.0 if inside else _dist_origin_polygon(Dv[hh.vertices])
                assert dist >= amin - 1e-9


def _dist_origin_polygon(Vs):
    best = np.inf
    for a, b in zip(Vs, np.roll(Vs, -1, axis=0)):
        e = b - a
        s = np.clip(-(a @ e) / (e @ e), 0, 1)
        best = min(best, np.linalg.norm(a + s * e))
    return best


# ------------------------------------------------------------------ the evidence catches protocol bugs
def _short_run(reference, monkeypatch=None, **kw):
    return simulate(reference.scenario, reference, seed=1, steps=220, **kw)


def test_evidence_fails_when_the_age_margin_is_dropped(reference, monkeypatch):
    """Break (C) — forget the disk's growth δa — and the run's own evidence shows it: some recorded
    bound falls below α_min (the check of check_run_file would fail)."""
    import setsynth.runtime.agent as agent
    from setsynth.runtime import batch, kernels_pass, separation
    ok = _short_run(reference, delay=2)
    assert ok.metrics["safety_bound_min"] >= reference.scenario.alpha_min

    def broken(shape, r0, C, ages, alpha_min, delta, sides=None):
        return separation.certify_rows(shape, r0, C, np.zeros_like(ages), alpha_min, delta, sides)
    monkeypatch.setattr(agent, "certify_rows", broken)
    monkeypatch.setattr(batch, "certify_rows", broken)          # the rows pass (homogeneous teams)
    # (and its small path and compiled rows, whichever this process takes)
    monkeypatch.setattr(batch, "certify_list", lambda sh, r, C, ages, *a: separation.certify_list(sh, r, C,
                        [0] * len(ages), *a))
    cert = kernels_pass.certify
    monkeypatch.setattr(kernels_pass, "certify", lambda sh, t, R, tab, A, c, ages, *a: cert(sh, t, R, tab, A, c,
                        np.zeros_like(ages), *a))
    bad = _short_run(reference, delay=2)
    assert bad.metrics["safety_bound_min"] < reference.scenario.alpha_min


def test_evidence_fails_when_the_tube_is_ignored(reference, monkeypatch):
    """Break the hold law (u = 0 instead of K(x − r̄)) and the tube check of the run file fails."""
    from setsynth.runtime import controllers
    monkeypatch.setattr(controllers.Tube, "hold", lambda self, x, r: np.zeros(self.K.shape[0]))
    bad = simulate(reference.scenario, reference, seed=1, steps=120)
    V = bad.protocol["tube_vertices"]
    E = ConvexHull(V).equations
    d = reference.scenario.model.dim
    off = (bad.state[1:, :, :d] - bad.reference[1:]).reshape(-1, d)
    assert np.max(off @ E[:, :d].T + E[:, d]) > 1e-3


def test_starts_too_close_are_a_scenario_error(reference):
    import dataclasses

    from setsynth.errors import ScenarioError
    sc = reference.scenario
    start = dict(sc.team.start)
    start[2] = np.array([-4.3, -39.2])                 # 1.2 m behind UAV 1: hold sets 0 m apart
    bad = dataclasses.replace(sc, team=dataclasses.replace(sc.team, start=start))
    with pytest.raises(ScenarioError, match="start too close"):
        simulate(bad, reference, seed=0, steps=5)


@pytest.mark.parametrize("delay,drop", [(2, 0.3), pytest.param(3, 0.3, marks=pytest.mark.slow)])
def test_reference_mission_under_delay_and_loss(reference, tmp_path, delay, drop):
    sc = reference.scenario
    out = tmp_path / "r.h5"
    run = simulate(sc, reference, seed=4, delay=delay, drop=drop, output=out)
    assert run.metrics["safe"] and run.metrics["complete"], run.metrics
    check_run_file(out, sc)


# ------------------------------------------------------------------ formation (topology.py)
def test_formation_slots_are_distinct_for_any_level_sizes():
    from setsynth.runtime.topology import topology
    t = topology([1, 2, 3, 4, 5], [1, 2, 2])          # the paper's predecessors
    assert {u: (t[u][0], t[u][1], t[u][2]) for u in t} == {
        1: (1, None, 0.0), 2: (2, 1, -0.5), 3: (2, 1, 0.5), 4: (3, 2, -0.5), 5: (3, 3, 0.5)}
    rng = np.random.default_rng(0)
    for q in range(150):
        sizes = [1] + list(rng.integers(1, 40, rng.integers(1, 8)))
        ids = list(range(1, sum(sizes) + 1))
        reach = (1.0, 2.5, np.inf)[q % 3]              # lateral units: the runtime's, from the radius
        t = topology(ids, sizes, reach)
        slots = np.array([(t[u][2], -(t[u][0] - 1)) for u in ids])     # (lateral, longitudinal) units
        D = np.linalg.norm(slots[:, None] - slots[None], axis=2) + 1e9 * np.eye(len(ids))
        assert D.min() >= 1.0 - 1e-12                                  # >= spacing apart
        for u in ids:      # a predecessor one level up at most one unit aside, or in the level one unit aside
            s, pre, lat, _ = t[u]
            assert (pre is None) == (s == 1)
            if pre is None:
                continue
            ps, _, plat, _ = t[pre]
            above = [t[v][2] for v in ids if t[v][0] == s - 1]
            near = min(above, key=lambda a: abs(a - lat))
            if abs(near - lat) <= reach:
                assert ps == s - 1 and plat == near
            else:                       # the neighbour towards the level above (no cycle: nearer to it)
                assert ps == s and abs(plat - lat) == 1.0 and abs(plat - near) < abs(lat - near)
            gap = np.hypot(lat - plat, s - ps)                         # slot to the predecessor's slot
            assert gap <= np.hypot(reach, 1.0) + 1e-12                 # local: within hypot(reach, 1) spacing
    with pytest.raises(ValueError, match="reach"):
        topology([1, 2], [1, 1], 0.5)


# ------------------------------------------------------------------ the assumptions are checked (A3)-(A5)
def _team(reference, **changes):
    import dataclasses

    from setsynth.runtime.families import load_runtime_families
    from setsynth.runtime.team import Team
    sc = reference.scenario
    team_changes = {k: v for k, v in changes.items() if k in ("start",)}
    top = {k: v for k, v in changes.items() if k not in ("start",)}
    sc2 = dataclasses.replace(sc, team=dataclasses.replace(sc.team, **team_changes), **top)
    cors, grid, _ = load_runtime_families(reference.path, sc)
    return sc2, Team(sc2, cors, grid)


@pytest.mark.parametrize("case,match", [
    ("velocity", "must start at rest"), ("radius", "perception.radius"), ("region", "overlaps obstacles"),
    ("holdset", "meets obstacles"), ("close", "start too close")])
def test_mission_assumptions_are_enforced(reference, case, match):
    from setsynth.errors import ScenarioError
    from setsynth.runtime.assumptions import check_mission
    sc = reference.scenario
    start = dict(sc.team.start)
    if case == "velocity":
        start[1] = np.array([-4.3, -38.0, 1.5, 0.0])
        sc2, team = _team(reference, start=start)
    elif case == "radius":
        sc2, team = _team(reference, perception_radius=0.5)
    elif case == "region":
        import dataclasses
        c0 = dataclasses.replace(sc.corridors[0], region=np.array([[-6.3, -23], [-3.3, -23], [-3.3, 1.5], [-6.3, 1.5]]))
        sc2, team = _team(reference, corridors=(c0,) + tuple(sc.corridors[1:]))
    elif case == "holdset":
        start[1] = np.array([-5.0, -21.9])          # its hold set reaches under the west wall of C1
        sc2, team = _team(reference, start=start)
    else:
        start[2] = np.array([-4.3, -39.2])
        sc2, team = _team(reference, start=start)
    with pytest.raises(ScenarioError, match=match):
        check_mission(sc2, team)
    check_mission(sc, _team(reference)[1])           # the reference itself passes


def test_tube_diameter_bounds_every_width():
    from setsynth.runtime.separation import Shape
    rng = np.random.default_rng(4)
    sh = Shape(np.array([[0.6, 0.3], [-0.6, 0.3], [-0.6, -0.3], [0.6, -0.3]]))   # anisotropic
    ang = rng.uniform(0, np.pi, 2000)
    N = np.c_[np.cos(ang), np.sin(ang)]
    assert np.max(sh.width(N)) <= sh.diameter + 1e-12
    assert sh.diameter > np.max(sh.sigW) + 0.05       # the candidate directions alone miss it


def test_a_tampered_tube_is_refused(reference):
    from setsynth.errors import StoreError
    from setsynth.runtime.families import load_runtime_families
    from setsynth.runtime.team import Team
    cors, grid, _ = load_runtime_families(reference.path, reference.scenario)
    import dataclasses
    bad = dataclasses.replace(grid, K=2.0 * grid.K)             # Ξ_0 is no longer invariant / in U
    with pytest.raises(StoreError):
        Team(reference.scenario, cors, bad)
    Team(reference.scenario, cors, grid)


def test_side_promise_rows_imply_separation():
    """(C) with a side promise: any r meeting the row is apart from every reference the other may
    have in B(c, δa) ∩ {e·ρ >= b} — exactly, on the tubes' vertices."""
    from setsynth.runtime.separation import Shape, certify_rows
    rng = np.random.default_rng(7)
    V = np.array([[0.6, 0.6], [-0.6, 0.6], [-0.6, -0.6], [0.6, -0.6]])
    sh = Shape(V)
    used = 0
    for _ in range(400):
        c = rng.uniform(-1, 1, 2)
        e = np.array([0.0, 1.0])
        b = float(e @ c)
        a = int(rng.integers(5, 60))                     # old knowledge: a big disk
        r0 = c + np.array([rng.uniform(-0.5, 0.5), -rng.uniform(1.8, 3.0)])   # behind it
        G, g, N, Q = certify_rows(sh, r0, c[None], [a], 0.5, 0.25, (e[None], np.array([b]), np.array([True])))
        if not np.allclose(N[0], -e):
            continue
        used += 1
        r = r0 + rng.uniform(-0.2, 0.2, 2)
        if np.any(G @ r > g):
            continue
        ang = rng.uniform(0, 2 * np.pi, 60)
        rho = c + 0.25 * a * np.sqrt(rng.uniform(0, 1, 60))[:, None] * np.c_[np.cos(ang), np.sin(ang)]
        for rj in rho[rho @ e >= b]:
            Dv = ((r + V)[:, None, :] - (rj + V)[None, :, :]).reshape(-1, 2)
            hh = ConvexHull(Dv)
            assert not np.all(hh.equations[:, 2] <= 0) and _dist_origin_polygon(Dv[hh.vertices]) >= 0.5 - 1e-9
    assert used > 100                                    # the half-space row was the one chosen


def test_clipped_slots_keep_the_whole_tube_inside_the_arena(reference):
    """A formation target outside the arena is moved in so that the target's hold set r + PΞ_0 lies
    in the arena (the lower bound once had the tube's extent with the wrong sign)."""
    sc, team = _team(reference)
    lo, hi = sc.constraints.arena_lower, sc.constraints.arena_upper
    V = team.shape.V
    for p in ([lo[0] - 5.0, lo[1] - 5.0], [hi[0] + 5.0, hi[1] + 5.0], [lo[0] - 1.0, hi[1] + 3.0]):
        r = team.clip_slot(np.array(p))
        H = r + V
        assert np.all(H >= lo - 1e-12) and np.all(H <= hi + 1e-12), (p, r)


def test_start_check_box_prefilter_keeps_the_verdict():
    """The start check skips an LP when the bounding boxes cannot hold a common ball of radius
    OVERLAP: on random polygon pairs (many touching or nearly so), whenever ``may_overlap`` says
    no, the LP's depth is at most OVERLAP."""
    from setsynth.runtime.assumptions import OVERLAP, _hrep, may_overlap, overlap_depth
    rng = np.random.default_rng(3)
    skipped = 0
    for _ in range(300):
        P = rng.normal(size=(6, 2))
        Q = rng.normal(size=(6, 2))
        # put Q next to P along x, at a gap in [−0.05, 0.05] (negative: overlapping boxes)
        Q[:, 0] += P[:, 0].max() - Q[:, 0].min() + rng.uniform(-0.05, 0.05)
        if not may_overlap(P.min(0), P.max(0), Q.min(0), Q.max(0)):
            skipped += 1
            assert overlap_depth(*_hrep(P), *_hrep(Q)) <= OVERLAP
    assert 50 < skipped < 300
    # two unit squares sharing an edge touch (depth 0) and are skipped; overlapping by 1e-6 are not
    sq = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert not may_overlap(sq.min(0), sq.max(0), sq.min(0) + [1.0, 0.0], sq.max(0) + [1.0, 0.0])
    assert may_overlap(sq.min(0), sq.max(0), sq.min(0) + [1.0 - 1e-6, 0.0], sq.max(0) + [1.0 - 1e-6, 0.0])


def _outside_wide_level_yaml(L: int = 51, width: int = 25, sp: float = 3.0, steps: int = 60) -> str:
    """A scenario written as an outside script would (not by setsynth.generate): the team heads +x
    (not the generator's +y), a leader then levels of ``width`` on their slots, the default
    communication radius (13 m) far below the level's width (72 m)."""
    levels, uid = [[1]], 2
    while uid <= L:
        levels.append(list(range(uid, min(uid + width, L + 1))))
        uid += width
    start = {1: (0.0, 0.0)}
    for k, lv in enumerate(levels[1:], start=1):       # lateral −w .. w along right = (0, −1)
        for i, u in enumerate(lv):
            start[u] = (-k * sp, -(i - (len(lv) - 1) / 2) * sp)
    ys = [p[1] for p in start.values()]
    lo, hi, x0 = min(ys) - 20, max(ys) + 20, 400.0
    st = ", ".join(f"{u}: [{p[0]}, {p[1]}]" for u, p in start.items())
    return f"""name: outside-wide
model: {{kind: double_integrator, dim: 2, Ts: 0.5}}
constraints:
  input_box: [0.5, 0.5]
  velocity_box: [2.0, 2.0]
  arena: {{lower: [{-sp * len(levels) - 20}, {lo}], upper: [{x0 + 60}, {hi}]}}
disturbance: {{Bd: input, box: [0.05, 0.05]}}
terminal: {{kind: max_rpi, Q: [1, 1, 1, 1], R: [10, 10]}}
corridors:
  - {{name: E, entrance: [{x0}, 0.3, 0, 0], exit: [{x0 + 20}, 0.3, 0, 0], R_in: 1.0, R_fin: 1.0, max_sets: 60,
     region: [[{x0 - 1.5}, -0.7], [{x0 + 21.5}, -0.7], [{x0 + 21.5}, 1.3], [{x0 - 1.5}, 1.3]]}}
obstacles:
  - [[{x0}, {lo}], [{x0 + 20}, {lo}], [{x0 + 20}, -0.7], [{x0}, -0.7]]
  - [[{x0}, 1.3], [{x0 + 20}, 1.3], [{x0 + 20}, {hi}], [{x0}, {hi}]]
team: {{levels: {levels}, start: {{{st}}}, goal: [{x0 + 50}, 0.3, 0, 0], spacing: {sp}}}
coordination: {{alpha_min: 0.5, alpha_max: 30.0}}
perception: {{radius: 6.5}}
simulation: {{steps: {steps}, seed: 3}}
"""


def _slot_errors(run, t, spacing):
    """Every follower's distance to its documented slot at logged step t (from the logged topology)."""
    X, lv, pre, lat, hd = run.state[t], run.level[t], run.predecessor[t], run.lateral[t], run.heading[t]
    err = []
    for k in np.flatnonzero(lv > 1):
        q = int(pre[k]) - 1
        h = hd[k].astype(float)
        slot = X[q, :2] + spacing * ((lat[k] - lat[q]) * np.array([h[1], -h[0]]) - (lv[k] - lv[q]) * h)
        err.append(float(np.linalg.norm(X[k, :2] - slot)))
    return np.array(err)


def test_a_wide_level_keeps_formation_with_the_default_radius(tmp_path, monkeypatch):
    """Levels of 25 behind a leader, 72 m wide, heading +x, communication radius 13 m (relays over
    80 m, so that the disks of the level's far members do not grow until they freeze it: docs §7.4):
    every follower hears its predecessor (the local rule of docs §5) and starts in the leader's frame,
    so in 240 steps there is no hold and no fallback and every follower stays within 2 m of its slot.
    The same run with the rule without chains (reach = ∞) misses slots by more than 5 m: level-2
    members 13 m or more from the leader never hear it. (With the default relay radius, 26 m, the far
    members freeze after ~120 steps under either rule: the liveness limit of §7.4, not solved here.)"""
    from setsynth.pipeline import build
    from setsynth.runtime import modes, simulate
    y = tmp_path / "wide.yaml"
    y.write_text(_outside_wide_level_yaml(steps=240).replace(
        "perception: {radius: 6.5}", "perception: {radius: 6.5}\ncommunication: {radius: 13.0, relay_radius: 80.0}"))
    fams = build(y, tmp_path / "f.h5", progress=None)
    run = simulate(fams.scenario, fams, steps=240)
    sp = fams.scenario.team.spacing
    assert run.metrics["safe"] and not run.events, run.events[:5]
    assert np.any(run.level[-1][np.asarray(run.predecessor[-1]) - 1] == run.level[-1])     # chains flown
    assert _slot_errors(run, 240, sp).max() <= 2.0
    real = modes._topology
    monkeypatch.setattr(modes, "_topology", lambda o, z, r: real(o, z, float("inf")))
    old = simulate(fams.scenario, fams, steps=240)
    assert _slot_errors(old, 240, sp).max() > 5.0


def test_a_mission_with_a_chained_level_completes(tmp_path):
    """A leader and a level of 7 at the default radius (13 m, spacing 2.5: reach 2.4 lateral units):
    the outer members follow their neighbours in the level (Δlevel = 0), the mission crosses its
    corridor and ends in formation, and the outside check recomputes every slot from the run file."""
    from setsynth.generate import grid_scenario
    from setsynth.pipeline import build
    from setsynth.runtime import simulate
    y = tmp_path / "g8.yaml"
    y.write_text(grid_scenario(8, 7, corridor=True))
    fams = build(y, tmp_path / "f.h5", progress=None)
    out = tmp_path / "g8.run.h5"
    run = simulate(fams.scenario, fams, output=out)
    pre, lv = np.asarray(run.predecessor[-1]), run.level[-1]
    assert np.sum((lv > 1) & (lv[np.maximum(pre, 1) - 1] == lv)) >= 2          # same-level predecessors
    assert run.metrics["safe"] and run.metrics["complete"], run.metrics
    check_run_file(out, fams.scenario)


@pytest.mark.parametrize("comm,spacing,want", [(13.0, 2.5, np.sqrt(2.6 ** 2 - 1)), (13.0, 6.5, 1.0),
                                               (13.0, 3.0, np.sqrt((13 / 6) ** 2 - 1)), (100.0, 2.5, np.sqrt(399.0)),
                                               (4.0, 2.5, 1.0)])
def test_the_formation_reach_is_half_the_radius(reference, comm, spacing, want):
    """Team.topo_reach: the largest lateral offset whose slot (one level up) is within comm / 2, at
    least one unit."""
    import dataclasses

    from setsynth.runtime.families import load_runtime_families
    from setsynth.runtime.team import Team
    sc = reference.scenario
    sc = dataclasses.replace(sc, comm_radius=comm, team=dataclasses.replace(sc.team, spacing=spacing))
    corridors, grid, _ = load_runtime_families(reference.path, sc)
    team = Team(sc, corridors, grid)
    assert team.spacing == max(spacing, team.spacing)
    s = team.spacing                                   # (raised to the certified spacing if below it)
    assert team.topo_reach == pytest.approx(max(1.0, np.sqrt(max((comm / (2 * s)) ** 2 - 1, 0.0))), rel=1e-12)
    if s == spacing:
        assert team.topo_reach == pytest.approx(want, rel=1e-12)
