"""Issue 9, round 4: per-call overhead of the runtime's small problems, the same bits as before.

Each rewrite is checked against the code it replaced (main 5f6489f, copied here verbatim) or
against the plain formula, on random data built to reach every branch and the boundaries."""
import math
import struct

import numpy as np
import pytest

from setsynth.runtime import families, qp
from setsynth.runtime.obstacles import _MAX, _fixed_candidates, best_direction, obstacle_row
from setsynth.runtime.qp import (
    _ACT2,
    _INF,
    ACT_REL,
    COUNTS,
    DEN_REL,
    DET_REL,
    PAR_REL,
    _cheapest_vertex,
    _floats2,
    _qconst,
    _qp2_small,
    _qp2_walk,
)


def _bits(v):
    """The exact bits of a float, a tuple of floats or None (== would equate 0.0 and −0.0)."""
    if v is None:
        return None
    return struct.pack(f"{len(v)}d", *v)


# ------------------------------------------------------------------ the line walk
def _walk_before(Q, q, G, g, tol):
    """:func:`~setsynth.runtime.qp._qp2_walk` as on main 5f6489f (verbatim but this docstring)."""
    a, b, c, ia, ib, ic = _qconst(Q)
    q0, q1 = _floats2(q)
    u0, u1 = -(ia * q0 + ib * q1), -(ib * q0 + ic * q1)
    if isinstance(G, np.ndarray) and tol >= 0:
        g = np.asarray(g, float)
        # feasible(u0, u1) first, without the rows' bounds: a row met with its bound g_i is met with
        # g_i + tol·max(1, |g_i|) >= g_i; a row that is not gets that bound in Python floats (the same
        # IEEE operations as the array form below)
        it = iter(G.ravel().tolist())      # (row-major: r0, r1 of each row in turn; no inner lists)
        for r0, r1, gi in zip(it, it, g.tolist()):
            v = r0 * u0 + r1 * u1
            if v > gi and v > gi + tol * max(1.0, abs(gi)):
                break
        else:
            COUNTS["u0"] += 1
            return (u0, u1)
        lim = g + tol * np.maximum(1.0, np.abs(g))          # the rows' bounds at once (rounded alike)
        rows = list(zip(G[:, 0].tolist(), G[:, 1].tolist(), g.tolist(), lim.tolist()))
    else:
        if isinstance(G, np.ndarray):
            G = G.tolist()
        rows = [(r0, r1, gi, gi + tol * max(1.0, abs(gi))) for (r0, r1), gi in zip(G, g)]
        for r0, r1, _, li in rows:         # feasible(u0, u1), inline
            if r0 * u0 + r1 * u1 > li:
                break
        else:
            COUNTS["u0"] += 1
            return (u0, u1)

    def feasible(x, y):
        for r0, r1, _, li in rows:
            if r0 * x + r1 * y > li:
                return False
        return True

    def cost(x, y):
        return 0.5 * (a * x * x + 2 * b * x * y + c * y * y) + q0 * x + q1 * y

    def enumeration():
        COUNTS["enumeration"] += 1
        return _qp2_small(Q, q, [(r[0], r[1]) for r in rows], [r[2] for r in rows], tol)

    zero = DEN_REL * (ia + ic)
    nn = []                                 # the rows' squared norms
    cand = []
    for i, (r0, r1, gi, _) in enumerate(rows):
        v = r0 * r0 + r1 * r1
        nn.append(v)
        e = r0 * u0 + r1 * u1 - gi
        if not e > 0:                       # met at u0 (or NaN): λ = e/den is not > 0, no candidate
            continue
        w0, w1 = ia * r0 + ib * r1, ib * r0 + ic * r1
        den = r0 * w0 + r1 * w1
        lam = e / den if den > zero * v else 0.0
        if lam > 0:
            x, y = u0 - lam * w0, u1 - lam * w1
            cc = 0.5 * (a * x * x + 2 * b * x * y + c * y * y) + q0 * x + q1 * y      # cost(x, y)
            if cc < _INF:
                cand.append((cc, i, x, y))
    cand.sort()
    for cc, i, x, y in cand:  # noqa: B007
        if feasible(x, y):
            COUNTS["one"] += 1
            return (x, y)
    # two active rows: one of them is violated at u0; walk along each such line
    big = math.sqrt(max(nn)) * PAR_REL      # PAR_REL |r_k| <= big for every row k
    best, bc = None, _INF
    for cc, i, x, y in cand:
        if cc >= bc:
            break
        r0, r1 = rows[i][0], rows[i][1]
        ni = math.sqrt(nn[i])
        thm = big * ni                       # at least every row's parallel threshold on this line
        nthm = -thm
        d0, d1 = -r1, r0
        lo, hi, klo, khi = -_INF, _INF, -1, -1
        for k, (s0, s1, _, lk) in enumerate(rows):
            if k == i:
                continue
            al = s0 * d0 + s1 * d1
            be = lk - (s0 * x + s1 * y)
            if al > thm or (al > 0.0 and al > math.sqrt(nn[k]) * PAR_REL * ni):
                t = be / al
                if t < hi:
                    hi, khi = t, k
            elif al < nthm or (al < 0.0 and -al > math.sqrt(nn[k]) * PAR_REL * ni):
                t = be / al
                if t > lo:
                    lo, klo = t, k
            elif be < 0:                     # parallel to the line (|al| within the row's threshold)
                lo, hi = 1.0, 0.0
                break
        if lo > hi:
            continue
        if lo > 0:
            k = klo
        elif hi < 0:
            k = khi
        else:
            return enumeration()
        if k < 0:
            continue
        ii, kk = (i, k) if i < k else (k, i)
        a0, a1, gA, _ = rows[ii]
        b0, b1, gB, _ = rows[kk]
        dd = a0 * b1 - a1 * b0
        if abs(dd) <= DET_REL * (math.sqrt(nn[ii]) * math.sqrt(nn[kk])):
            return enumeration()
        vx, vy = (gA * b1 - a1 * gB) / dd, (a0 * gB - gA * b0) / dd
        if not feasible(vx, vy):
            return enumeration()
        vc = cost(vx, vy)
        if vc < bc:
            best, bc = (vx, vy), vc
    if best is None:
        return enumeration()
    # more than two lines through the optimum (a degenerate vertex): the enumeration's choice among
    # the pairs of them, the cheapest as rounded, the first pair in index order among equals
    vx, vy = best
    act = [k for k, (r0, r1, gk, _) in enumerate(rows)        # |r·v − g| <= ACT_REL max(|r|, |g|)
           if (e := abs(r0 * vx + r1 * vy - gk)) <= ACT_REL * abs(gk) or e * e <= _ACT2 * nn[k]]
    if len(act) > 2:
        best = _cheapest_vertex([rows[k][:3] for k in act], feasible, cost)
        if best is None:
            return enumeration()
    COUNTS["walk"] += 1
    return best


def walk_problems(seed, n=600):
    """Random 2-variable QPs reaching every path of the walk: u0 feasible (also within the
    tolerance only), one active row, two (a box corner), three lines through the optimum,
    duplicated and parallel rows, infeasible, tiny and huge bounds, non-finite bounds."""
    rng = np.random.default_rng(seed)
    for s in range(n):
        m = int(rng.integers(1, 24))
        M = rng.normal(size=(2, 2))
        Q = 2 * np.eye(2) if s % 2 else M @ M.T + 0.1 * np.eye(2)
        G = rng.normal(size=(m, 2))
        q = rng.normal(size=2) * rng.choice([0.1, 5.0, 50.0])
        kind = s % 8
        if kind == 0:                                      # u0 inside, some rows within the tolerance of it
            u0 = -np.linalg.solve(Q, q)
            g = G @ u0 + rng.choice([-1e-12, 0.0, 1e-10, 0.5], size=m)
        else:
            g = G @ rng.normal(size=2) + rng.uniform(0.01, 1.0, size=m)
        if kind == 1:                                      # the motion box, the target far on a diagonal
            e = np.vstack([np.eye(2), -np.eye(2)])
            G, g, q = np.vstack([G, e]), np.r_[g + 1.0, np.full(4, 0.3)], np.array([-40.0, -40.0])
        elif kind == 2:                                    # duplicated and parallel rows
            G, g = np.vstack([G, G[:3], 2 * G[:2]]), np.r_[g, g[:3], 2 * g[:2] + 1e-3]
        elif kind == 3:                                    # x_0 <= -1 and x_0 >= 1: infeasible
            G, g = np.vstack([G, [[1.0, 0.0], [-1.0, 0.0]]]), np.r_[g, -1.0, -1.0]
        elif kind == 4:                                    # three lines through one vertex (rounded)
            c = rng.uniform(0.1, 1.0, size=2)
            nv = rng.normal(size=2)
            nv /= np.linalg.norm(nv)
            if nv @ [1.0, 1.0] < 0:
                nv = -nv
            G = np.vstack([G, np.eye(2), nv])
            g, q = np.r_[g + 2.0, c, nv @ c], -4 * (c + 3 * rng.uniform(0.5, 1.0, size=2))
        elif kind == 5:                                    # large and tiny bounds: max(1, |g|) both ways
            g = g * rng.choice([1e-6, 1.0, 1e6], size=len(g))
        elif kind == 6 and len(g) > 1:                     # non-finite bounds
            g = g.copy()
            g[int(rng.integers(len(g)))] = rng.choice([np.inf, -np.inf, np.nan])
        elif kind == 7:                                    # a zero row
            G = np.vstack([G, [0.0, 0.0]])
            g = np.r_[g, rng.choice([-1.0, 1.0])]
        yield Q, q, G, np.asarray(g, float)


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")     # the non-finite bounds
@pytest.mark.parametrize("seed", range(3))
def test_walk_same_bits_and_paths_as_before(seed):
    """Arrays (as the governor and qp2 call it) and lists, several tolerances (a negative one too):
    the same answer bit for bit and the same path counted."""
    seen = set()
    for Q, q, G, g in walk_problems(seed):
        for tol in (qp.FEAS_TOL, 0.0, 1e-3, -1e-9):
            for args in ((G, g), (G.tolist(), g.tolist())):
                COUNTS.clear()
                want = _walk_before(Q, q, *args, tol)
                paths = dict(COUNTS)
                COUNTS.clear()
                got = _qp2_walk(Q, q, *args, tol)
                assert _bits(got) == _bits(want)
                assert dict(COUNTS) == paths
                seen.update(paths)
    assert seen == {"u0", "one", "walk", "enumeration"}


# ------------------------------------------------------------------ the set index of a corridor
def test_index_of_screen_same_as_every_set(team, monkeypatch):
    """Points on the sets' facets (within ±1e-9 of ``h + tol``, where rounding decides), far away
    and at large scale: the index of the plain formula, and the screen skips most sets."""
    exact = []
    real = families.le_all

    def spy(a, b):
        exact.append(1)
        return real(a, b)
    monkeypatch.setattr(families, "le_all", spy)
    rng = np.random.default_rng(9)
    seen, tests, calls = set(), 0, 0
    for cor in team.corridors:
        sets = cor.sets
        n = sets[0][0].shape[1]
        for tol in (1e-9, 0.0, 1e-9):
            for _ in range(200):
                H, h = sets[int(rng.integers(len(sets)))]
                x = np.asarray(cor.centers[int(rng.integers(len(cor.centers)))], float)
                x = x + rng.normal(size=n) * rng.choice([0.01, 1.0, 10.0])
                if rng.random() < 0.6:                    # onto a facet: H_i x − h_i − tol of about ±1e-9 or 0
                    i = int(rng.integers(len(h)))
                    gap = h[i] + tol + rng.choice([-1e-9, -1e-13, 0.0, 1e-13, 1e-9]) - H[i] @ x
                    x = x + gap * H[i] / (H[i] @ H[i])
                if rng.random() < 0.05:
                    x = x * 1e6
                want = next((j for j, (H, h) in enumerate(sets) if (H @ x <= h + tol).all()), -1)
                exact.clear()
                assert cor.index_of(x, tol) == want
                seen.add(want)
                tests += len(exact)
                calls += 1
    assert -1 in seen and len(seen) > 10
    assert tests < 0.5 * calls * len(team.corridors[0].sets)      # the screen does skip sets


# ------------------------------------------------------------------ the free space
def test_free_options_regions_same_as_le_all(team):
    """A corridor region's piece is in the options exactly when ``A r <= b`` (the tube's rows of
    the region): references on the regions' facets (±1e-12, where rounding decides), inside,
    outside, one after another (the screen remembers the row that failed)."""
    from setsynth.runtime.agent import Agent
    uid = min(team.starts)
    ag = Agent(uid, team, np.r_[team.starts[uid], np.zeros(team.model.A.shape[0] - team.model.dim)])
    tb = team.tube
    regs = [(tb.region_rows(c.region), tb.region_piece(c.region)) for c in team.corridors]
    rng = np.random.default_rng(3)
    d = team.model.dim
    lo, hi = team.model.arena_lo, team.model.arena_hi
    seen, n = set(), 0
    while n < 3000:
        (A, b), _ = regs[int(rng.integers(len(regs)))]
        if rng.random() < 0.7:                 # near a facet of a region
            i = int(rng.integers(len(b)))
            r = rng.uniform(lo, hi)
            r = r + (b[i] + rng.choice([-1e-12, 0.0, 1e-12, -0.5, 0.5]) - A[i] @ r) * A[i] / (A[i] @ A[i])
        else:
            r = rng.uniform(lo, hi, size=d)
        r.setflags(write=False)
        ag.r = r
        try:
            opts = ag._free_options()
        except RuntimeError:                    # inside an obstacle: no reference can be there
            continue
        want = [P for (A, b), P in regs if qp.le_all(A @ r, b)]
        got = opts[1:]
        assert len(got) == len(want) and all(a[0] is w[0] and a[1] is w[1] for a, w in zip(got, want))
        seen.add(len(want))
        n += 1
    assert seen >= {0, 1}


# ------------------------------------------------------------------ the obstacle row

def _obstacle_row_before(points, normals, shape, r, v=None):
    """:func:`~setsynth.runtime.obstacles.obstacle_row` as on main 5f6489f (verbatim but this docstring)."""
    P = np.asarray(points, float)
    W0, off0, M = _fixed_candidates(P, normals, shape)
    W = []
    if v is not None:
        W.append(np.asarray(v, float))
    if P.shape[1] == 3:
        nb = best_direction(P, shape.hull_vertices, r)
        if nb is not None:
            W.append(nb)
    r = np.asarray(r, float)
    room = W0 @ r - off0
    best = int(room.argmax())
    if not W:
        return W0[best], float(off0[best])
    if P.shape[1] == 2 and len(W) == 1:
        # one more candidate (2-D): its offset from one product with [P; −V] (the same bits as
        # the rows of W @ P.T and (−W) @ V.T)
        w = W[0]
        vals = M @ w
        off = _MAX(vals[: len(P)]) + _MAX(vals[len(P):])        # .max() without its wrapper
        return (w, float(off)) if w @ r - off > room[best] else (W0[best], float(off0[best]))
    Wx = np.vstack(W)
    offx = np.max(Wx @ P.T, axis=1) + shape.support(-Wx)
    roomx = Wx @ r - offx
    k = int(np.argmax(roomx))
    if roomx[k] > room[best]:                      # the first of equal candidates, as one argmax
        return Wx[k], float(offx[k])
    return W0[best], float(off0[best])


def test_obstacle_row_2d_same_bits_as_before(team):
    """Each obstacle of the reference, references around it, with the closest-point normal, a
    random unit vector and none: the same row and offset, bit for bit."""
    from setsynth.runtime.modes import closest_point
    rng = np.random.default_rng(5)
    lo, hi = team.model.arena_lo, team.model.arena_hi
    chosen = set()
    for k, ob in enumerate(team.obstacles):
        for _ in range(300):
            r = rng.uniform(lo, hi)
            q, inside = closest_point(ob, r)
            if inside:
                continue
            v = (r - q) / np.sqrt((r - q) @ (r - q))
            w = rng.normal(size=2)
            for vv in (v, w / np.linalg.norm(w), None):
                got = obstacle_row(ob, team.ob_normals[k], team.shape, r, vv)
                want = _obstacle_row_before(ob, team.ob_normals[k], team.shape, r, vv)
                assert got[0].tobytes() == want[0].tobytes() and _bits((got[1],)) == _bits((want[1],))
                if vv is not None:
                    chosen.add(got[0] is vv or got[0].tobytes() == np.asarray(vv).tobytes())
    assert chosen == {True, False}              # both the extra candidate and a fixed one won
