"""Issue 9, the agents' own step (sixth round): each shortcut checked bit for bit against the code it
replaces (kept here), on random cases with ties, points on obstacle boundaries, 2-D and 3-D (the runs
themselves: the run hashes, tests/test_batch.py)."""
import copy
import math

import numpy as np
import pytest

from setsynth.runtime import modes as modes_mod
from setsynth.runtime.agent import Agent
from setsynth.runtime.families import SCREEN
from setsynth.runtime.modes import Modes, _samples, blocked_sample, closest_point, edges, segment_clear_2d
from setsynth.runtime.obstacles import obstacle_row
from setsynth.runtime.team import Team


def _bits(v):
    return np.asarray(v, float).tobytes()


def _square(lo=0.0, hi=1.0):
    return np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi]])


def _polygons(rng, n):
    """Random convex polygons (CCW), a unit square and a thin sliver among them."""
    out = [_square(), np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 1e-3]])]
    while len(out) < n:
        k = int(rng.integers(3, 8))
        ang = np.sort(rng.uniform(0, 2 * np.pi, k))
        c = rng.normal(size=2) * 3
        P = c + rng.uniform(0.5, 3.0) * np.column_stack([np.cos(ang), np.sin(ang)])
        e, f = P[1] - P[0], P[2] - P[0]
        if abs(e[0] * f[1] - e[1] * f[0]) > 1e-6:
            out.append(P)
    return out


# ------------------------------------------------------------------ one sample of a segment
def test_blocked_sample_is_segment_clear_2d_of_that_sample():
    """blocked_sample(…, s) is ``not segment_clear_2d`` of the one row ``a + s D`` (the same bits
    of the sample: checked), on random segments, samples on vertices and edges, and distances equal
    to rho (ties: not blocked)."""
    rng = np.random.default_rng(51)
    seen = set()
    for poly in _polygons(rng, 40):
        rows = edges(poly)[3]
        for _ in range(30):
            u = rng.random()
            if u < 0.2:                                   # from a vertex along an edge (on the boundary)
                i = int(rng.integers(len(poly)))
                a, b = poly[i], poly[(i + 1) % len(poly)]
            elif u < 0.3:                                 # from inside
                a, b = poly.mean(axis=0), rng.normal(size=2) * 6
            else:
                a, b = rng.normal(size=2) * 6, rng.normal(size=2) * 6
            D = b - a
            S = _samples(int(rng.integers(2, 40)))
            P = a + S[:, None] * D
            rho = float(rng.choice([0.25, 0.5, rng.uniform(0.05, 2.0)]))
            for j, s in enumerate(S.tolist()):
                al, Dl = a.tolist(), D.tolist()
                assert _bits([al[0] + s * Dl[0], al[1] + s * Dl[1]]) == _bits(P[j])
                got = blocked_sample(rows, al, Dl, s, rho)
                assert got == (not segment_clear_2d(poly, P[j:j + 1], rho))
                if got:
                    assert not segment_clear_2d(poly, P, rho)
                seen.add(got)
    assert seen == {True, False}


@pytest.mark.parametrize("rho", [0.25, 0.5])
def test_blocked_sample_at_exactly_rho_and_on_the_boundary(rho):
    """A sample at distance exactly rho is clear (``< rho``), one a hair nearer is blocked; samples
    on an edge or a vertex are inside (``>= 0``) — as segment_clear_2d decides."""
    sq = _square()
    rows = edges(sq)[3]
    for p, want in [((0.5, 1.0 + rho), False), ((0.5, np.nextafter(1.0 + rho, 0.0)), True),
                    ((1.0 + rho, 0.5), False), ((-rho, 0.25), False), ((0.5, 1.0), True), ((1.0, 1.0), True),
                    ((0.0, 0.3), True), ((0.5, 0.5), True)]:
        al, Dl = list(p), [0.0, 0.0]
        assert blocked_sample(rows, al, Dl, 0.0, rho) == want
        assert blocked_sample(rows, al, Dl, 0.0, rho) == (not segment_clear_2d(sq, np.array([p]), rho))


def _visible_old(md, a, b, al=None, bl=None) -> bool:
    """Modes.visible before the probes (main 81465ed), on index arrays."""
    T = md.T
    if not T.obstacles:
        return True
    rho = modes_mod._half_width(T.shape)
    if T.obstacles_far(a, modes_mod._length_bound(a, b, al, bl) + rho):
        return True
    D = b - a
    L = np.sqrt(D @ D)
    near = T.obstacles_near(a, L + rho)
    if not len(near):
        return True
    seg_lo, seg_hi = np.minimum(a, b), np.maximum(a, b)
    near = near[~(np.any(seg_hi < T.ob_lo[near] - rho, axis=1)
                  | np.any(seg_lo > T.ob_hi[near] + rho, axis=1))].tolist()
    if not len(near):
        return True
    S = _samples(max(2, int(L / 0.25) + 1))
    for k in near:
        ob = T.obstacles[k]
        if ob.shape[1] == 2:
            if not segment_clear_2d(ob, a + S[:, None] * D, rho):
                return False
            continue
        for s in S:
            p = a + s * D
            q, inside = closest_point(ob, p)
            if inside or np.linalg.norm(q - p) < rho:
                return False
    return True


def _ro(v):
    v = np.array(v, float)
    v.setflags(write=False)
    return v


def test_visible_same_answer_as_before_the_probes(team):
    """Random segments round the reference's obstacles (ends inside, on vertices and edges, at the
    tube's half width from an edge), with the Python-float box filter and with the array one."""
    rng = np.random.default_rng(52)
    md = Modes(min(team.starts), team)
    rho = modes_mod._half_width(team.shape)
    big = copy.copy(team)
    big._ob_boxes = None                          # the > 16 obstacles path (arrays)
    mb = Modes(min(team.starts), big)
    seen = set()
    for k, ob in enumerate(team.obstacles):
        c, n = ob.mean(axis=0), team.ob_normals[k]
        for _ in range(150):
            u = rng.random()
            if u < 0.15:
                a = ob[int(rng.integers(len(ob)))]
            elif u < 0.3:                                  # at rho from the middle of an edge
                i = int(rng.integers(len(ob)))
                a = 0.5 * (ob[i] + ob[(i + 1) % len(ob)]) + rho * n[i]
            else:
                a = c + rng.normal(size=2) * rng.uniform(0.5, 12.0)
            b = c + rng.normal(size=2) * rng.uniform(0.5, 12.0) if rng.random() < 0.8 else ob[0] + 0.0
            a, b = _ro(a), _ro(b)
            want = _visible_old(md, a, b)
            assert md.visible(a, b) is want
            assert md.visible(a, b, a.tolist(), b.tolist()) is want
            assert mb.visible(a, b) is want
            seen.add(want)
    assert seen == {True, False}


# ------------------------------------------------------------------ closest points by the object
def test_closest_point_of_a_team_obstacle_same_bits_as_of_a_copy(team):
    """The edge rows taken by the object (read-only, owning) give the bits of ``edges`` of a writable
    copy (its bytes), for points inside, outside, on edges and vertices."""
    rng = np.random.default_rng(53)
    for ob in team.obstacles:
        assert not ob.flags.writeable and ob.base is None
        cp = ob.copy()
        pts = [ob[i] for i in range(len(ob))] + [0.5 * (ob[0] + ob[1]), ob.mean(axis=0)]
        pts += list(ob.mean(axis=0) + rng.normal(size=(200, 2)) * 5)
        for p in pts:
            q1, in1 = closest_point(ob, p)
            q2, in2 = closest_point(cp, p)
            assert _bits(q1) == _bits(q2) and in1 == in2
    assert modes_mod._probe_data(cp) is None                 # a writable array: never by its id


def test_team_obstacles_are_read_only_copies_of_the_scenarios(reference):
    """Even of a scenario whose obstacles are writable (a caller's arrays): the team's own copies."""
    from setsynth.runtime.families import load_runtime_families
    cors, grid, _ = load_runtime_families(reference.path, reference.scenario)
    sc = copy.copy(reference.scenario)
    object.__setattr__(sc, "obstacles", tuple(np.array(o) for o in reference.scenario.obstacles))
    T = Team(sc, cors, grid)
    assert len(T.obstacles) == len(sc.obstacles) > 0
    for o, s in zip(T.obstacles, sc.obstacles):
        assert _bits(o) == _bits(s) and not o.flags.writeable and o.base is None and s.flags.writeable
        assert modes_mod._probe_data(o) is not None


# ------------------------------------------------------------------ obstacles near a point
def _near_old(T, p, radius):
    """Team.obstacles_near on arrays (the formula the Python-float path reproduces)."""
    if T._ob_box is None:
        return []
    gap = np.maximum(np.maximum(T.ob_lo - p, p - T.ob_hi), 0.0)
    return np.flatnonzero(np.sqrt(np.add.reduce(gap * gap, axis=1)) <= radius).tolist()


def _fake_team(obstacles, d):
    """A Team with just the obstacle boxes (what obstacles_near reads)."""
    T = object.__new__(Team)
    T.obstacles = obstacles
    T.ob_lo = np.array([o.min(axis=0) for o in obstacles]).reshape(-1, d)
    T.ob_hi = np.array([o.max(axis=0) for o in obstacles]).reshape(-1, d)
    T._ob_box = (T.ob_lo.min(axis=0).tolist(), T.ob_hi.max(axis=0).tolist()) if len(obstacles) else None
    T._ob_boxes = list(zip(T.ob_lo.tolist(), T.ob_hi.tolist())) if len(obstacles) <= 16 else None
    T._gap_last = T._near_last = None
    return T


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("n_ob", [0, 3, 16, 30])
def test_obstacles_near_same_indices_as_the_array_formula(d, n_ob):
    """The unrolled 2-D gaps, the 3-D loop and the array path: the same indices as the array formula,
    for points on box faces and corners, inside boxes and at a gap equal to the radius; the list form
    is the array's ``tolist()``; a read-only point's gaps remembered, a writable one's not."""
    rng = np.random.default_rng(54 + d + n_ob)
    obs = [c + rng.uniform(0.2, 2.0, size=(5, d)) for c in rng.uniform(-10, 10, size=(n_ob, d))]
    T = _fake_team(obs, d)
    hits = 0
    for _ in range(600):
        u = rng.random()
        if n_ob and u < 0.3:                                    # on a face or a corner of a box
            k = int(rng.integers(n_ob))
            p = np.where(rng.random(d) < 0.5, T.ob_lo[k], T.ob_hi[k])
            if rng.random() < 0.5:
                j = int(rng.integers(d))
                p[j] = rng.uniform(T.ob_lo[k, j], T.ob_hi[k, j])
        else:
            p = rng.uniform(-14, 14, size=d)
        radius = float(rng.choice([0.0, 1.0, 2.5, rng.uniform(0, 6)]))
        if n_ob and u > 0.9:                                    # the radius equal to a box's gap
            want = _near_old(T, p, np.inf)
            gap = np.maximum(np.maximum(T.ob_lo - p, p - T.ob_hi), 0.0)
            radius = float(np.sqrt(np.add.reduce(gap * gap, axis=1))[want[0]])
        if rng.random() < 0.5:
            p = _ro(p)
        want = _near_old(T, p, radius)
        got = T.obstacles_near(p, radius)
        assert got.dtype == np.intp and got.tolist() == want
        assert T.obstacles_near_list(p, radius) == want
        hits += bool(want)
    assert n_ob == 0 or hits > 50


def test_gaps_of_a_writable_point_are_not_remembered():
    T = _fake_team([_square(), _square(3.0, 4.0)], 2)
    p = np.array([2.0, 2.0])
    assert T.obstacles_near_list(p, 1.5) == [0, 1]
    p[:] = [0.5, 0.5]                                          # changed in place: recomputed
    assert T.obstacles_near_list(p, 0.1) == [0]


# ------------------------------------------------------------------ the free space's region screen
def _free_options_old(agent):
    """Agent._free_options before this round (main 81465ed), without the corridor-exit rows (none
    here) and the screen: the obstacle rows from the index array, every region tested in full."""
    T, tb, r = agent.T, agent.T.tube, agent.r
    Ga, ga = tb.arena_piece()
    rows = rhs = None
    near = T.obstacles_near(r, T.R)
    if len(near):
        rows, rhs = [Ga], []
        for k in near.tolist():
            ob = T.obstacles[k]
            q, inside = closest_point(ob.copy(), r)                  # (a copy: the edges' bytes path)
            v = r - q
            nv = math.sqrt(v.dot(v))
            if inside or nv < 1e-9:
                raise RuntimeError("inside")
            if nv > T.R:
                continue
            n, off = obstacle_row(ob, T.ob_normals[k], T.shape, r, v / nv)
            rows.append(-n[None, :])
            rhs.append(-off)
    out = [(Ga, ga) if rows is None or len(rows) == 1 else
           (np.concatenate(rows), np.concatenate([ga, np.array(rhs, float)]))]
    for A, _b, G, g, _Al, bl in agent._regions:
        if all(v <= bi for v, bi in zip(A.dot(r).tolist(), bl)):
            out.append((G, g))
    return out


def test_free_options_same_as_before(team):
    """The obstacle rows and the corridors' region pieces at random references (on region facets,
    inside, outside, near and on obstacles), the screen's last-failed row carried between calls as
    in a run."""
    rng = np.random.default_rng(55)
    uid = min(team.starts)
    ag = Agent(uid, team, np.r_[team.starts[uid], np.zeros(team.model.A.shape[0] - team.model.dim)])
    ag._free_options()                                         # builds _regions
    ins = obst = 0
    for _ in range(3000):
        j = int(rng.integers(len(ag._regions)))
        A, b, *_ = ag._regions[j]
        lo, hi = team.model.arena_lo[:2], team.model.arena_hi[:2]
        r = rng.uniform(lo, hi) if rng.random() < 0.5 else (b[0] - 0.0) * A[0] + rng.normal(size=2) * 3
        if rng.random() < 0.4:                   # inside the region, then onto the facet the screen tests
            for _ in range(200):
                r = rng.uniform(lo, hi)
                if np.all(A @ r <= b):
                    break
            i = ag._region_last[j] if rng.random() < 0.7 else int(rng.integers(len(b)))
            r = r + (b[i] - A[i] @ r) * A[i] / (A[i] @ A[i])
        ag.r = _ro(r)
        try:
            want = _free_options_old(ag)
        except RuntimeError:
            with pytest.raises(RuntimeError):
                ag._free_options()
            continue
        got = ag._free_options()
        assert len(got) == len(want)
        assert _bits(got[0][0]) == _bits(want[0][0]) and _bits(got[0][1]) == _bits(want[0][1])
        for (G1, g1), (G2, g2) in zip(got[1:], want[1:]):
            assert G1 is G2 and g1 is g2
        ins += len(want) > 1
        obst += len(want[0][1]) > len(team.tube.arena_piece()[1])
    assert ins > 20 and obst > 100


def test_region_screen_unrolled_is_the_loop():
    """The screen's two-term sum and absolute sum (unrolled) against the loop, including signed zeros:
    the same comparison with the bound."""
    rng = np.random.default_rng(56)
    vals = [0.0, -0.0, 1.0, -1.0, 1e-300, -3.5, 7.25]
    for _ in range(20000):
        a0, a1, r0, r1, bi = (float(rng.choice(vals)) if rng.random() < 0.3 else float(rng.normal() * 10)
                              for _ in range(5))
        v, w = a0 * r0, a1 * r1
        s, sa = v + w, abs(v) + abs(w)
        s2 = sa2 = 0.0
        for ak, rk in zip((a0, a1), (r0, r1)):
            x = ak * rk
            s2 += x
            sa2 += abs(x)
        assert (s > bi + SCREEN * (sa + abs(bi))) == (s2 > bi + SCREEN * (sa2 + abs(bi)))


# ------------------------------------------------------------------ a grid follower's transitions
class _Know:
    def __init__(self, detected):
        self.detected, self.aggregated, self.exited, self.log = set(detected), {}, {}, []


@pytest.mark.parametrize("corridors", [True, False])
@pytest.mark.parametrize("detected", [(), (0,), (1,)])
def test_grid_follower_before_a_crossing_detects_corridor_zero_only(team, corridors, detected):
    T = copy.copy(team)
    if not corridors:
        T.corridors = []
    follower = next(u for u in T.initial_order if Modes(u, T).level != 1)
    md = Modes(follower, T)
    x = np.r_[T.starts[follower], np.zeros(T.model.A.shape[0] - T.model.dim)]
    md.update(0, x, _Know(detected), [])
    want = "approach" if corridors and 0 in detected else "grid"
    assert md.mode == want and md.corridor == (0 if want == "approach" else -1)


def test_probe_index_is_a_sample_index():
    rng = np.random.default_rng(57)
    for _ in range(2000):
        al, Dl = rng.normal(size=2).tolist(), (rng.normal(size=2) * rng.choice([0.0, 1.0, 1e3])).tolist()
        n = int(rng.integers(2, 100))
        j = modes_mod._probe_index(*rng.normal(size=2).tolist(), al, Dl, n)
        assert 0 <= j < n
    assert math.isfinite(modes_mod._probe_index(1.0, 1.0, [0.0, 0.0], [0.0, 0.0], 5))


def test_visible_probes_only_polygons_of_few_edges(reference, monkeypatch):
    """A polygon of more than ``PROBE_EDGES`` edges is not probed (its 1 + k probes would cost more
    than the sampled test they may spare), and ``visible`` gives the answer of the code before the
    probes for it and for the reference's 4-gons (probed) in the same team."""
    import dataclasses

    from setsynth.runtime.families import load_runtime_families
    sc = reference.scenario
    ang = np.linspace(0.0, 2 * np.pi, 33)[:-1]
    gon = np.column_stack([30.0 + 2.0 * np.cos(ang), 3.0 + 2.0 * np.sin(ang)])   # 32 edges
    sc2 = dataclasses.replace(sc, obstacles=list(sc.obstacles) + [gon])
    cors, grid, _ = load_runtime_families(reference.path, sc)
    T = Team(sc2, cors, grid)
    big = len(T.obstacles) - 1
    assert len(T.obstacles[big]) > modes_mod.PROBE_EDGES >= len(T.obstacles[0])
    probed = []
    real = modes_mod._probe_data
    monkeypatch.setattr(modes_mod, "_probe_data", lambda P: probed.append(len(P)) or real(P))
    calls = []
    real_bs = modes_mod.blocked_sample
    monkeypatch.setattr(modes_mod, "blocked_sample", lambda rows, *a: calls.append(len(rows)) or real_bs(rows, *a))
    md = Modes(min(T.starts), T)
    rng = np.random.default_rng(57)
    seen = set()
    for ob in (T.obstacles[big], T.obstacles[0]):
        c = ob.mean(axis=0)
        for _ in range(120):
            a = _ro(c + rng.normal(size=2) * rng.uniform(0.5, 8.0))
            b = _ro(c + rng.normal(size=2) * rng.uniform(0.5, 8.0))
            want = _visible_old(md, a, b)
            assert md.visible(a, b) is want
            seen.add(want)
    assert seen == {True, False}
    assert len(T.obstacles[big]) in probed                  # the 32-gon was near a segment...
    assert calls and all(n <= modes_mod.PROBE_EDGES for n in calls)   # ...and never probed


@pytest.mark.parametrize("case", ["zero_edge", "huge", "fine"])
def test_probe_data_refuses_what_blocked_sample_cannot_compute(case):
    """``_probe_data`` clears a polygon for the probes only when every edge has positive length and
    every coordinate is below 1e100 (no division by zero, no overflow to inf or NaN in
    ``blocked_sample``); writable arrays and views are not cached at all."""
    P = {"zero_edge": [[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 1.0]],
         "huge": [[0.0, 0.0], [1e100, 0.0], [0.0, 1.0]],
         "fine": [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]}[case]
    poly = _ro(P)
    rows, c0, c1, ok = modes_mod._probe_data(poly)
    assert ok is (case == "fine")
    if case == "zero_edge":                       # what the guard spares the probe
        with pytest.raises(ZeroDivisionError):
            blocked_sample(rows, [5.0, 5.0], [0.0, 1.0], 0.5, 0.1)
    w = np.array(P)
    assert modes_mod._probe_data(w) is None and modes_mod._probe_data(_ro(P + [[0.0, 0.0]])[:-1]) is None
