"""Issue 9, the agents' own step (round 12): each shortcut checked bit for bit against the code it
replaces (kept here), on edge cases (distances at the perception radius to the ulp, references on
region facets, NaN and infinite ones) and on the reference mission's calls (the runs themselves: the
run hashes, tests/test_batch.py)."""
import copy
import math

import numpy as np
import pytest

from setsynth.runtime import agent as agent_mod
from setsynth.runtime import simulate
from setsynth.runtime.agent import Agent, StackedRows, clear_of
from setsynth.runtime.families import SCREEN
from setsynth.runtime.modes import closest_point
from setsynth.runtime.obstacles import obstacle_row


def _agent(team):
    uid = min(team.starts)
    return Agent(uid, team, np.r_[team.starts[uid], np.zeros(team.model.A.shape[0] - team.model.dim)])


def _ro(r):
    r = np.array(r, float)
    r.setflags(write=False)
    return r


def _free_options_before(self):
    """``Agent._free_options`` before this round (main ebf4124), verbatim but for ``self``'s screen
    state kept under other names (``_o_regions``, ``_o_last``)."""
    T, tb = self.T, self.T.tube
    Ga, ga = tb.arena_piece()
    r = self.r
    rows = rhs = None
    near = T.obstacles_near_list(r, T.R)
    if near:
        rows, rhs = [Ga], []
        for k in near:
            ob = T.obstacles[k]
            q, inside = closest_point(ob, r)
            v = r - q
            nv = math.sqrt(v.dot(v))
            if inside or nv < 1e-9:
                raise RuntimeError(f"UAV {self.id}: reference {r} inside obstacles[{k}]")
            if nv > T.R:
                continue
            n, off = obstacle_row(ob, T.ob_normals[k], T.shape, r, v / nv)
            rows.append(-n[None, :])
            rhs.append(-off)
    agg = self.know.aggregated
    if agg and self.modes.mode in ("grid", "depart", "done"):
        know = self.know
        for c, cor in enumerate(T.corridors):
            if c not in agg or len(know.exited.get(c, {})) >= T.n_uav:
                continue
            d = T.model.dim
            e = cor.exit[:d]
            v = r - e
            nv = math.sqrt(v.dot(v))
            n = v / nv if nv > 1e-9 else cor.axis
            rr = cor.R_fin + T.shape.radius + T.alpha_min
            if n.dot(v) >= rr:
                if rows is None:
                    rows, rhs = [Ga], []
                rows.append(-n[None, :])
                rhs.append(-(n.dot(e) + rr))
    options = [(Ga, ga) if rows is None or len(rows) == 1 else
               (np.concatenate(rows), np.concatenate([ga, np.array(rhs, float)]))]
    regions = getattr(self, "_o_regions", None)
    if regions is None:
        regions = self._o_regions = []
        for cor in T.corridors:
            A, b = tb.region_rows(cor.region)
            regions.append((A, b) + tb.region_piece(cor.region) + (A.tolist(), b.tolist()))
        self._o_last = [0] * len(regions)
    if regions:
        last = self._o_last
        rl = r.tolist()
        d2 = len(rl) == 2
        if d2:
            r0, r1 = rl
        for j, (A, _b, G, g, Al, bl) in enumerate(regions):
            i = last[j]
            if d2:
                a0, a1 = Al[i]
                v, w = a0 * r0, a1 * r1
                s, sa = v + w, abs(v) + abs(w)
            else:
                s = sa = 0.0
                for ak, rk in zip(Al[i], rl):
                    v = ak * rk
                    s += v
                    sa += abs(v)
            bi = bl[i]
            if s > bi + SCREEN * (sa + abs(bi)):
                continue
            for i, (v, bi) in enumerate(zip(A.dot(r).tolist(), bl)):
                if not v <= bi:
                    last[j] = i
                    break
            else:
                options.append((G, g))
    return options


def _same_options(got, want):
    assert len(got) == len(want)
    for (G1, g1), (G2, g2) in zip(got, want):
        assert G1.shape == G2.shape and G1.tobytes() == G2.tobytes()
        assert g1.shape == g2.shape and g1.tobytes() == g2.tobytes()


def _edge_points(team, rng):
    """References that reach the screen's edges: at the perception radius from the obstacles' box
    (to the ulp, along an axis and a diagonal), on and beside each region's facets, inside regions,
    random ones, and NaN / infinite ones."""
    d = team.model.dim
    P = np.concatenate([np.asarray(o, float) for o in team.obstacles])
    lo, hi = P.min(axis=0), P.max(axis=0)
    R = float(team.R)
    pts = []
    mid = 0.5 * (lo + hi)
    for ax in range(d):
        for side, base in ((1.0, hi), (-1.0, lo)):
            p = mid.copy()
            p[ax] = base[ax] + side * R
            for k in range(-3, 4):                   # k ulps either side of the radius
                q = p.copy()
                for _ in range(abs(k)):
                    q[ax] = np.nextafter(q[ax], np.inf * side * np.sign(k))
                pts.append(q)
    c = hi + R / math.sqrt(d)                        # a corner: the diagonal distance about R
    for s in np.linspace(-1e-12, 1e-12, 9):
        pts.append(c + s)
    for cor in team.corridors:
        A, b = team.tube.region_rows(cor.region)
        inside = []
        for _ in range(2000):
            r = rng.uniform(team.model.arena_lo[:d], team.model.arena_hi[:d])
            r = rng.uniform(lo - 20, hi + 20) if rng.random() < 0.5 else r
            if np.all(A @ r <= b):
                inside.append(r)
        inside += [np.linalg.lstsq(A[:d], b[:d], rcond=None)[0]]
        for r in inside[:20]:
            pts.append(r)
            for i in range(len(b)):                   # onto facet i, then a few ulps and 1e-9 out
                f = r + (b[i] - A[i] @ r) * A[i] / (A[i] @ A[i])
                pts.append(f)
                for e in (1e-15, 1e-12, 1e-9, 1e-6):
                    pts.append(f + e * A[i])
                    pts.append(f - e * A[i])
    for o in team.obstacles:                         # around each obstacle (its rows, or inside it)
        o = np.asarray(o, float)
        for _ in range(60):
            u = rng.normal(size=d)
            pts.append(o[int(rng.integers(len(o)))] + rng.uniform(0.0, 1.2 * R) * u / np.linalg.norm(u))
    pts += list(np.array([32.0, 5.0]) + rng.uniform(0.0, 1.3 * R, size=(200, 1)) * np.array([1.0, 1.0]))
    pts += list(rng.uniform(team.model.arena_lo[:d], team.model.arena_hi[:d], size=(300, d)))
    pts += list(rng.uniform(lo - 3 * R, hi + 3 * R, size=(300, d)))
    nan = mid.copy()
    nan[0] = np.nan
    pts += [nan, mid + np.inf, mid - np.inf, np.full(d, 1e200), np.full(d, -1e200)]
    return np.array(pts, float)


def _with_triangle(reference):
    """The reference team with one more obstacle, a right triangle, whose bounding box reaches points
    the triangle does not (near by its box, skipped by its distance: no row)."""
    import dataclasses

    from setsynth.runtime.families import load_runtime_families
    from setsynth.runtime.team import Team
    sc = reference.scenario
    tri = np.array([[28.0, 1.0], [32.0, 1.0], [28.0, 5.0]])
    cors, grid, _ = load_runtime_families(reference.path, sc)
    return Team(dataclasses.replace(sc, obstacles=list(sc.obstacles) + [tri]), cors, grid)


@pytest.mark.parametrize("exits, radius, tri", [(False, None, False), (True, None, False), (False, 0.05, False),
                                                (False, None, True)])
def test_clear_screen_same_options_as_before(team, reference, exits, radius, tri):
    """Where :func:`clear_of` is True, ``_free_options(clear=True)`` is the old computation's answer
    bit for bit (no obstacle row, no region); where it is False the full path runs (and is that
    answer too). With the corridor-exit rows (an aggregated corridor) and without; with a perception
    radius of 0.05 m (a copy of the team), so that references inside a corridor region are far from
    the walls and only the region part of the screen keeps them from being clear; with a triangle
    among the obstacles (near by its box, no row: the arena's cached piece, as before)."""
    rng = np.random.default_rng(1207)
    if tri:
        team = _with_triangle(reference)
    if radius is not None:
        team = copy.copy(team)
        team.R = radius
        team._gap_last = team._near_last = None
    ag = _agent(team)
    if exits:
        ag.know.aggregated = {c: {1: 1} for c in range(len(team.corridors))}
        assert ag.modes.mode in ("grid", "depart", "done")
    pts = _edge_points(team, rng)
    ok = clear_of(team, pts)
    assert ok.dtype == bool and ok.shape == (len(pts),)
    seen = {True: 0, False: 0}
    regions = extra = skipped = 0          # options with a region; with obstacle or exit rows; near, no row
    ga_arena = team.tube.arena_piece()
    for p, c in zip(pts, ok.tolist()):
        ag.r = _ro(p)
        try:
            with np.errstate(invalid="ignore", over="ignore"):
                want = _free_options_before(ag)
        except RuntimeError:
            assert not c
            with pytest.raises(RuntimeError), np.errstate(invalid="ignore", over="ignore"):
                ag._free_options(c)
            continue
        if c:                                          # the screen: no obstacle row, no region
            assert not team.obstacles_near_list(ag.r, team.R)
        with np.errstate(invalid="ignore", over="ignore"):
            got = ag._free_options(c)
        _same_options(got, want)
        assert (got[0][0] is ga_arena[0]) == (want[0][0] is ga_arena[0])   # the cached piece, or new arrays
        seen[c] += 1
        regions += len(want) > 1
        extra += len(want[0][1]) > len(ga_arena[1])
        skipped += bool(team.obstacles_near_list(ag.r, team.R)) and len(want[0][1]) == len(ga_arena[1])
    assert seen[True] > 150 and seen[False] > 100 and regions > 20 and extra > 50
    assert skipped > 3 or not tri
    assert not clear_of(team, pts[-5:-2]).any()       # NaN and ±inf: compute


def test_clear_screen_at_the_radius():
    """The obstacle part of the screen against ``obstacles_near_list`` on a line through the radius:
    True only where the list is empty; False within a relative 1e-11 beyond the radius (a screen),
    True from there on."""
    class T:                                           # what clear_of and obstacles_near_list read
        pass
    from setsynth.runtime.team import Team
    ob = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 2.0], [0.0, 2.0]])
    team = object.__new__(Team)
    team.obstacles = [ob]
    team.ob_lo, team.ob_hi = ob.min(axis=0)[None], ob.max(axis=0)[None]
    team._ob_box = (team.ob_lo.min(axis=0).tolist(), team.ob_hi.max(axis=0).tolist())
    team._ob_boxes = list(zip(team.ob_lo.tolist(), team.ob_hi.tolist()))
    team._gap_last = team._near_last = None
    team.R = 6.5
    team.corridors = []
    team.tube = None
    xs = [3.0 + 6.5]
    for _ in range(40):
        xs.append(np.nextafter(xs[-1], np.inf))
    xs += [3.0 + 6.5 * (1 + e) for e in (1e-12, 1e-11, 1e-10, -1e-12)]
    R = np.array([[x, 1.0] for x in xs])
    ok = clear_of(team, R).tolist()
    for x, c in zip(xs, ok):
        empty = not team.obstacles_near_list(np.array([x, 1.0]), team.R)
        assert not c or empty
        if x >= 3.0 + 6.5 * (1 + 1e-11):
            assert c
    assert not ok[0] and ok[-2]


def _stacked_min(monkeypatch):
    monkeypatch.setattr(agent_mod.StackedRows, "MIN", 1)


def test_reference_mission_screen_wiring(reference, monkeypatch):
    """The reference mission batched with every step's rows stacked (``StackedRows.MIN`` = 1): at every
    call the screen's row is the agent's r(t−1) bit for bit, and the options the step uses are the old
    computation's; the run is the one of the agent path (no screen)."""
    _stacked_min(monkeypatch)
    real_free, real_clear = Agent._free_options, StackedRows.clear
    calls = {True: 0, False: 0}
    box = {}

    def clear(self, k, T):
        box["k"], box["R"] = k, self.R[k].tobytes()
        return real_clear(self, k, T)

    def free(self, clear=False):
        if box:
            assert self.r.tobytes() == box.pop("R")
        want = _free_options_before(self)
        got = real_free(self, clear)
        _same_options(got, want)
        calls[bool(clear)] += 1
        return got
    monkeypatch.setattr(StackedRows, "clear", clear)
    monkeypatch.setattr(Agent, "_free_options", free)
    sc = reference.scenario
    a = simulate(sc, reference, seed=0, steps=100, batched=True)
    monkeypatch.undo()
    b = simulate(sc, reference, seed=0, steps=100, batched=False)
    assert calls[True] > 100 and calls[False] > 40
    for name in ("state", "input", "mode", "action", "reference"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes()


# ------------------------------------------------------------------ the stacked rows' gather
class _Rows:
    """The attributes of :class:`~setsynth.runtime.batch.Rows` that StackedRows reads."""

    def __init__(self, rng, L, d, G=None):
        cnt = rng.integers(0, 6, size=L)
        cnt[rng.random(L) < 0.2] = 0                       # agents without any row (C)
        self.off = np.concatenate([[0], np.cumsum(cnt)])
        P = int(self.off[-1])
        self.A = np.repeat(np.arange(L), cnt)
        self.ids, self.ages, self.c = rng.integers(1, 99, P), rng.integers(0, 4, P), rng.integers(0, 9, P)
        B = rng.normal(size=(P, d))
        if P:                                              # signed zeros, NaN payloads, infinities, subnormals
            f = B.reshape(-1)
            f[rng.random(f.size) < 0.1] = -0.0
            raw = f.view(np.uint64)
            nan = rng.random(f.size) < 0.05
            raw[nan] = np.uint64(0x7FF0000000000001) + rng.integers(0, 1000, size=int(nan.sum()), dtype=np.uint64)
            f[rng.random(f.size) < 0.03] = -np.inf
            f[rng.random(f.size) < 0.03] = 5e-324
        self.G = B if G is None else G(B)
        self.g = rng.normal(size=P)
        self.N, self.Q = rng.normal(size=(P, d)), rng.normal(size=P)


def _stacked_before(rows, R, delta):
    """``StackedRows.__init__``'s G and g before this round (main ebf4124): the 2-D fancy assignment."""
    L, d = R.shape
    m = 2 * d
    P = len(rows.g)
    n = P + m * L
    G = np.empty((n, d))
    g = np.empty(n)
    A = np.asarray(rows.A, np.int64)
    at = np.arange(P) + m * A
    G[at] = rows.G
    g[at] = rows.g
    end = np.asarray(rows.off[1:], np.int64) + m * np.arange(1, L + 1)
    mv = (end - m)[:, None] + np.arange(m)
    E = np.vstack([np.eye(d), -np.eye(d)])
    G[mv] = E
    s = agent_mod.motion_step(delta, d)
    g[mv] = np.concatenate([R + s, -(R - s)], axis=1)
    return G, g


@pytest.mark.parametrize("d", [2, 3])
def test_stacked_rows_gather_same_bytes(d):
    """The gather of rows as d·8-byte items against numpy's 2-D fancy assignment: every byte (NaN
    payloads, −0.0, ±inf, subnormals), empty steps and agents without rows; rows given as a
    non-contiguous view, as float32 or as a list take the fancy assignment (the same bytes too)."""
    rng = np.random.default_rng(1212 + d)
    def strided(B):
        W = np.zeros((len(B), 2 * d))
        W[:, ::2] = B
        return W[:, ::2]
    def f32(B):
        with np.errstate(invalid="ignore", over="ignore"):
            return B.astype(np.float32)
    kinds = [None, strided, f32]
    for L in (1, 2, 5, 60, 300):
        for kind in kinds:
            rows = _Rows(rng, L, d, kind)
            if kind is kinds[1]:
                assert not rows.G.flags.c_contiguous or len(rows.g) == 0
            R = rng.normal(size=(L, d)) * 10.0 ** rng.integers(-3, 4, size=(L, 1))
            delta = float(rng.uniform(0.01, 2.0))
            G0, g0 = _stacked_before(rows, R, delta)
            st = StackedRows(rows, R, delta)
            assert st.G.shape == G0.shape and st.G.dtype == G0.dtype and st.G.tobytes() == G0.tobytes()
            assert st.g.tobytes() == g0.tobytes()
    rows = _Rows(rng, 4, d)
    rows.G = rows.G.tolist()                               # a list: the fancy assignment
    R = rng.normal(size=(4, d))
    G0, g0 = _stacked_before(rows, R, 0.3)
    assert StackedRows(rows, R, 0.3).G.tobytes() == G0.tobytes()


# ------------------------------------------------------------------ the messages' packed blocks
def _pack_blocks_before(msgs, M, off):
    """``messages.pack_blocks`` before this round (main ebf4124), returning the blocks."""
    from setsynth.runtime.messages import own_rows
    n = len(msgs)
    off = np.asarray(off, np.int64)
    own = off[:-1] + np.arange(n)
    B = np.empty((len(M) + n, M.shape[1]))
    rel = np.ones(len(B), bool)
    rel[own] = False
    B[rel] = M
    B[own] = own_rows(msgs)
    a, b = own.tolist(), (off[1:] + np.arange(1, n + 1)).tolist()
    return [B[i:j] for i, j in zip(a, b)]


@pytest.mark.parametrize("d", [2, 3])
def test_pack_blocks_same_bytes_as_before(d):
    """Every message's cached block against the masked/fancy assignment's: NaN payloads, −0.0, ±inf
    in the relayed rows, side promises or none, messages without relayed rows, one message; the
    relayed rows as a strided view or float32 (the old assignment: the same bytes too)."""
    from setsynth.runtime.messages import Message, Relay, pack_blocks
    rng = np.random.default_rng(1221 + d)
    c = 5 + 2 * d
    for n in (1, 2, 9, 200):
        for kind in ("plain", "strided", "f32"):
            cnt = rng.integers(0, 6, n)
            cnt[rng.random(n) < 0.3] = 0
            off = np.concatenate([[0], np.cumsum(cnt)])
            M = rng.normal(size=(int(off[-1]), c))
            f = M.reshape(-1)
            f[rng.random(f.size) < 0.1] = -0.0
            nan = rng.random(f.size) < 0.05
            pay = rng.integers(0, 99, int(nan.sum()), dtype=np.uint64)
            f.view(np.uint64)[nan] = np.uint64(0x7FF8000000000001) + pay
            f[rng.random(f.size) < 0.03] = np.inf
            if kind == "strided":
                W = np.zeros((len(M), 2 * c))
                W[:, ::2] = M
                M = W[:, ::2]
            elif kind == "f32":
                with np.errstate(invalid="ignore", over="ignore"):
                    M = M.astype(np.float32)
            msgs = []
            for k in range(n):
                side = (rng.normal(size=d), float(rng.normal()), int(rng.integers(0, 50)))
                side = None if rng.random() < 0.5 else side
                ref = _ro(rng.normal(size=d) * 10.0 ** rng.integers(-3, 4))
                msgs.append(Message(k + 1, int(rng.integers(0, 99)), np.zeros(2 * d), ref, "grid", -1, 0, -1, 2, ref,
                                    (), None, Relay(None), int(rng.integers(-1, 60)), side))
            want = _pack_blocks_before(msgs, M, off)
            pack_blocks(msgs, M, off)
            for m, w in zip(msgs, want):
                got = m.__dict__["_block"]
                assert got.shape == w.shape and got.dtype == w.dtype and got.tobytes() == w.tobytes()


def test_region_screen_has_an_absolute_floor_for_subnormal_rows():
    """Session 11's review: with a subnormal region row the relative margin SCREEN·M underflows to 0,
    and ``R.dot(A.T)`` rounds the products otherwise than the exact test's ``A.dot(r)``; the screen
    must then leave the decision to the exact test (never say "outside" where the test keeps it)."""
    from setsynth.runtime.agent import clear_of
    from setsynth.runtime.team import Team

    class _Tube:
        def region_rows(self, reg):
            return reg

    class _Cor:
        def __init__(self, reg):
            self.region = reg

    t = 2.0 ** -1074
    cases = [([[t, 3 * 2.0 ** -1000]], [1.0, 2.0 ** -75]), ([[3 * 2.0 ** -1000, t]], [2.0 ** -75, 1.0])]
    for A0, r0 in cases:
        A, r, b = np.array(A0), np.array(r0), np.array([2 * t])
        T = object.__new__(Team)
        T.obstacles, T.R, T.tube, T.corridors = [], 1.0, _Tube(), [_Cor((A, b))]
        R = np.vstack([r] * 20)
        inside = bool((A.dot(r) <= b).all())           # the exact test of _free_options
        screened = clear_of(T, R)
        assert not (screened.any() and inside)


def test_free_options_region_screen_has_the_same_floor():
    """``_free_options``' own first-row screen, in the same subnormal case: the region the exact test
    keeps (``A.dot(r) <= b``) must be among the options."""
    from setsynth.runtime.agent import Agent

    t = 2.0 ** -1074
    A, r, b = np.array([[t, 3 * 2.0 ** -1000]]), np.array([1.0, 2.0 ** -75]), np.array([2 * t])
    Ga, ga = np.array([[1.0, 0.0]]), np.array([10.0])
    G, g = np.array([[0.0, 1.0]]), np.array([5.0])

    class _Tube:
        def arena_piece(self):
            return Ga, ga

        def region_rows(self, reg):
            return A, b

        def region_piece(self, reg):
            return G, g

    class _T:
        tube, R, corridors = _Tube(), 1.0, [type("C", (), {"region": 0})()]

        def obstacles_near_list(self, p, radius):
            return []

    ag = object.__new__(Agent)
    ag.T, ag.r, ag._regions = _T(), r, None
    ag.know = type("K", (), {"aggregated": {}})()
    ag.modes = type("M", (), {"mode": "grid"})()
    r.setflags(write=False)
    opts = ag._free_options()
    kept = bool((A.dot(r) <= b).all())
    assert any(o[0] is G for o in opts) == kept
