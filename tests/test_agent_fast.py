"""Issue 9: the agent's own step made cheaper without changing a bit of any run.

Each shortcut whose equivalence is not obvious is checked here against the formula it replaces (bit
for bit, or the same decision), on random data with the edge cases that a wrong margin or a wrong
comparison would get wrong. The runs themselves are checked by the run hashes (tests/test_batch.py).
"""
import numpy as np
import pytest

from conftest import assumed_eager
from setsynth.runtime import dmpc, modes, smallqp
from setsynth.runtime.agent import Agent


def _agent(team):
    uid = min(team.starts)
    return Agent(uid, team, np.r_[team.starts[uid], np.zeros(team.model.A.shape[0] - team.model.dim)])


# ------------------------------------------------------------------ exact bounds before the formulas
def _near_threshold(rng, d, dist):
    """Differences e with ‖e‖ within a few ulps … 1e-8 of dist, one axis dominant or spread."""
    out = []
    for _ in range(400):
        u = rng.normal(size=d)
        if rng.random() < 0.5:                       # one axis dominant: max|e_k| close to ‖e‖
            u[1:] *= 10.0 ** rng.integers(-12, -4)
        u /= np.linalg.norm(u)
        rel = rng.choice([0.0, 1e-16, -1e-16, 4e-16, -4e-16, 1e-10, -1e-10, 1e-9, -1e-9, 3e-9, -3e-9, 1e-8])
        out.append(u * dist * (1.0 + rel))
    return out


@pytest.mark.parametrize("d", [2, 3])
def test_far_same_answer_as_the_norm(d):
    rng = np.random.default_rng(d)
    cases = _near_threshold(rng, d, 0.5)
    cases += [rng.normal(size=d) * 10.0 ** rng.integers(-160, 3) for _ in range(400)]
    cases += [np.zeros(d), np.r_[0.5, np.zeros(d - 1)], np.r_[np.zeros(d - 1), -0.5]]
    for e in cases:
        b = rng.normal(size=d) * 10.0 ** rng.integers(-2, 3)
        a = b + e
        ee = a - b
        assert modes._far(a, b, 0.5) is bool(np.sqrt(ee @ ee) >= 0.5)


@pytest.mark.parametrize("d", [2, 3])
def test_length_bound_is_above_the_computed_length(d):
    rng = np.random.default_rng(10 + d)
    for _ in range(2000):
        a = rng.normal(size=d) * 10.0 ** rng.integers(-3, 4)
        D = rng.normal(size=d) * 10.0 ** rng.integers(-170, 4)
        if rng.random() < 0.3:
            D[rng.integers(d):] = 0.0                 # along an axis: the bound's equality case
        b = a + D
        D = b - a
        assert modes._length_bound(a, b) >= np.sqrt(D @ D)


def test_visible_same_answer_with_and_without_the_early_exit(team, monkeypatch):
    """Segments near the reference mission's obstacles and far from them: the answer is the array
    formula's (the early exit switched off)."""
    md = modes.Modes(min(team.starts), team)
    lo, hi = team.ob_lo.min(axis=0), team.ob_hi.max(axis=0)
    rng = np.random.default_rng(3)
    pts = [rng.uniform(lo - 40.0, hi + 40.0) for _ in range(300)]
    pairs = [(p, p + rng.normal(size=2) * rng.choice([0.1, 2.0, 20.0])) for p in pts]
    for k in range(len(team.obstacles)):              # segments along an obstacle's box, just clear of it
        lo_k, hi_k = team.ob_lo[k], team.ob_hi[k]
        for gap in (-0.05, 0.05):
            y = hi_k[1] + modes._half_width(team.shape) + gap
            pairs.append((np.array([lo_k[0] - 3.0, y]), np.array([hi_k[0] + 3.0, y])))
    fast = [md.visible(a, b) for a, b in pairs]
    monkeypatch.setattr(type(team), "obstacles_far", lambda self, p, radius: False)
    slow = [md.visible(a, b) for a, b in pairs]
    monkeypatch.setattr(team, "_ob_boxes", None)        # the box filter on arrays too
    slowest = [md.visible(a, b) for a, b in pairs]
    assert fast == slow == slowest
    assert 0 < sum(fast) < len(fast)                 # both answers occur


# ------------------------------------------------------------------ the assumed trajectory, by rows


def test_assumed_rows_read_without_the_rest_same_bits(team):
    a = _agent(team)
    H = a.ASSUMED_HORIZON
    n = team.model.A.shape[0]
    rng = np.random.default_rng(1)
    for k in (0, 1, 2, 4, H, H + 3):
        preds = rng.normal(size=(k, n)) * 3 if k else []
        r = rng.normal(size=team.model.dim) * 10
        full = assumed_eager(team, preds, r, H)
        assert np.asarray(a._assumed(preds, r)).tobytes() == full.tobytes()
        for lo, hi in ((0, 1), (1, 3), (2, 5), (0, len(full)), (3, H)):
            lazy = a._assumed(preds, r, batch=False)                 # (the step's batch: test_slots_fast)
            part = lazy[lo:hi]
            assert part.tobytes() == full[lo:hi].tobytes()
            assert lazy._value is None or hi == len(full)          # the rest is not computed
            assert not part.flags.writeable
            assert lazy[lo:hi].tobytes() == part.tobytes() and lazy[0:1].tobytes() == full[0:1].tobytes()
            wider = lazy[max(lo - 1, 0):min(hi + 2, len(full))]    # more rows than kept: computed
            assert wider.tobytes() == full[max(lo - 1, 0):min(hi + 2, len(full))].tobytes()
        lazy = a._assumed([row for row in preds] if k else [], r)  # a list of plan states
        assert lazy[1:4].tobytes() == full[1:4].tobytes()


# ------------------------------------------------------------------ DMPC: the check, the work arrays
def _old_check(st, x, z, Ge, ge, pbar_prev):
    """FollowerDMPC._check as written on arrays before (main ea5f1aa)."""
    nm = st._nm
    if z is None or len(z) != st.nz or not np.isfinite(z).all():
        return None
    if not (np.abs(z[:nm]) <= st._ubox).all():
        return None
    pbar = z[nm:]
    if not (Ge @ pbar <= ge).all():
        return None
    if not (-(st._HS @ pbar) <= st._h0 - st._HS @ pbar_prev).all():
        return None
    X = (st._PhiS @ x + st._GamS @ z).reshape(st.N, -1)
    if not ((X - st.cg.S @ pbar) @ st._H0T <= st._hcheck).all():
        return None
    return X


def test_dmpc_check_same_answers_as_the_array_formula(team):
    rng = np.random.default_rng(7)
    st = team.dmpc(2)
    nm, d, n = st._nm, team.model.dim, team.model.A.shape[0]
    ub = st._ubox
    seen = set()
    for _ in range(3000):
        z = np.r_[rng.uniform(-1.2, 1.2, nm) * ub, rng.normal(size=d) * 0.01]
        x = np.r_[z[nm:], np.zeros(n - d)] + rng.normal(size=n) * 0.01
        Ge = rng.normal(size=(3, d))
        ge = Ge @ z[nm:] + rng.choice([-1e-3, 1.0], size=3)
        pprev = z[nm:] + rng.normal(size=d) * rng.choice([0.001, 5.0])
        kind = rng.integers(6)
        j = rng.integers(nm)
        if kind == 1:
            z[j] = ub[j] * rng.choice([-1.0, 1.0])                    # on the box: allowed
        elif kind == 2:
            z[j] = np.nextafter(ub[j], np.inf) * rng.choice([-1.0, 1.0])   # one ulp out
        elif kind == 3:
            z[rng.integers(len(z))] = rng.choice([np.nan, np.inf, -np.inf])
        elif kind == 4:
            z[:nm] *= 1e-3                                           # well inside
        want = _old_check(st, x, z, Ge, ge, pprev)
        for h13 in (None, st._h0 - st._HS @ pprev):
            got = st._check(x, z, Ge, ge, pprev, h13)
            assert (got is None) == (want is None)
            if want is not None:
                assert got.tobytes() == want.tobytes()
        seen.add(want is None)
    assert seen == {True, False}


def test_dmpc_daqp_rows_as_built_afresh(team, monkeypatch):
    """The per-agent DAQP arrays (fixed rows and zeros set once): every solve gets exactly the
    arrays built afresh, whatever rows the solves before it had."""
    st = team.dmpc(3)
    nm, nf, d, n = st._nm, st.n_fixed, team.model.dim, team.model.A.shape[0]
    seen = []
    real = dmpc.daqp_solve

    def spy(H, f, A, bu, bl):
        seen.append((A.copy(), bu.copy()))
        return real(H, f, A, bu, bl)
    monkeypatch.setattr(dmpc, "daqp_solve", spy)
    rng = np.random.default_rng(4)
    p = np.asarray(team.starts[min(team.starts)], float)
    x = np.r_[p, np.zeros(n - d)]
    Ga, ga = team.tube.arena_piece()
    for k in (2, 5, 2, 5, 0, 2):
        Gs = rng.normal(size=(k, d))
        gs = Gs @ p + rng.uniform(0.5, 2.0, k)
        slots = p + rng.normal(size=(3, d)) * 0.2
        seen.clear()
        st.solve(x, p, slots, [(Ga, ga)], (Gs, gs))
        assert len(seen) == 1
        A, bu = seen[0]
        Ge, ge = np.concatenate([Ga, Gs]), np.concatenate([ga, gs])
        want = np.zeros((nf + len(ge), st.nz))
        want[:nf] = st.fixed
        want[nf:, nm:] = Ge
        assert A.tobytes() == want.tobytes()
        hsp = st._HS @ p
        uf = np.concatenate([st._ub, st._hfix - st._H0Phi @ x, st._h13 - hsp])
        assert bu.tobytes() == np.concatenate([uf, ge - 1e-7]).tobytes()


def test_daqp_clipped_lower_bounds_kept_only_when_constant():
    rng = np.random.default_rng(2)
    M = rng.normal(size=(3, 3))
    H, f = M @ M.T + np.eye(3), rng.normal(size=3)
    A, bu = rng.normal(size=(4, 3)), np.ones(4)
    bl = np.full(4, -np.inf)
    z1, s1 = smallqp.daqp_solve(H, f, A, bu, bl)
    bl[:] = -0.01                                     # a writable array changed in place: honoured
    z2, s2 = smallqp.daqp_solve(H, f, A, bu, bl)
    assert s1 == s2 == "optimal"
    assert np.all(A @ z2 >= -0.01 - 1e-8) and not np.array_equal(z1, z2)
    ro = np.full(4, -np.inf)
    ro.setflags(write=False)
    z3, _ = smallqp.daqp_solve(H, f, A, bu, ro)
    z4, _ = smallqp.daqp_solve(H, f, A, bu, ro)       # the kept clipped copy: the same answer
    assert z3.tobytes() == z4.tobytes() == z1.tobytes()


# ------------------------------------------------------------------ modes and team helpers
def test_slot_offset_recomputed_when_the_heading_bits_change(team):
    from setsynth.formation import right_of
    md = modes.Modes(min(team.starts), team)
    rng = np.random.default_rng(8)
    md.lateral, md.pre_lateral = 1, -1
    h = None
    for _ in range(300):
        if h is None or rng.random() < 0.6:           # a new heading, or the same one again
            h = rng.normal(size=2)
            h /= np.linalg.norm(h)
            if rng.random() < 0.3:
                h = np.nextafter(h, np.inf)             # one ulp away from the last
        if rng.random() < 0.2:
            md.lateral = int(rng.integers(-2, 3))
        if rng.random() < 0.2:                          # a predecessor one level up, or in the same level
            md.pre_rise = float(rng.integers(0, 2))
        want = team.spacing * ((md.lateral - md.pre_lateral) * right_of(h) - md.pre_rise * h)
        got = md.slot_offset(h.copy())
        assert got.tobytes() == want.tobytes() and not got.flags.writeable


def test_clip_slot_of_a_sum_same_bits(team):
    lo = team.model.arena_lo + team.shape.support(-np.eye(2))
    hi = team.model.arena_hi - team.shape.support(np.eye(2))
    rng = np.random.default_rng(6)
    for _ in range(500):
        p = rng.uniform(lo - 5, hi + 5)
        off = rng.normal(size=2) * 3
        assert team.clip_slot(p, off).tobytes() == np.clip(p + off, lo, hi).tobytes()
        assert team.clip_slot(p).tobytes() == np.clip(p, lo, hi).tobytes()


def test_obstacle_gap_remembered_only_for_constant_points(team):
    p = np.array(team.ob_lo.min(axis=0)) - 30.0
    R = float(np.linalg.norm([30.0, 30.0]))
    assert team.obstacles_far(p, R - 1.0) and not team.obstacles_far(p, R + 1.0)
    p += 29.0                                         # a writable point changed in place: not stale
    assert not team.obstacles_far(p, R - 1.0)
    q = np.array(team.ob_lo.min(axis=0)) - 30.0
    q.setflags(write=False)
    assert team.obstacles_far(q, R - 1.0) and list(team.obstacles_near(q, R - 1.0)) == []
    assert len(team.obstacles_near(q, R + 1.0)) > 0


def test_side_promise_dominance_same_as_allclose(team):
    rng = np.random.default_rng(11)
    a = _agent(team)
    for _ in range(300):
        a.t = int(rng.integers(0, 50))
        base = rng.normal(size=2)
        base /= np.linalg.norm(base)
        sides = []
        for _ in range(int(rng.integers(0, 5))):
            if rng.random() < 0.5:                    # on either side of allclose's tolerance
                tol = 1e-8 + 1e-5 * np.abs(base)
                ax = base + rng.choice([-1.0, 1.0], size=2) * tol * (1.0 + rng.choice([-1e-4, 1e-4], size=2))
            else:
                ax = base + rng.choice([0.0, 1e-9, 1e-5, 1e-3]) * rng.normal(size=2)
            if rng.random() < 0.2:
                ax[0] = base[0] = 0.0 if rng.random() < 0.5 else base[0]
            sides.append((ax, float(rng.normal()), int(rng.integers(0, 120))))
        a.sides = list(sides)
        b = float(rng.normal())
        a._promise_side(base, b)
        until = a.t + team.side_horizon
        want = [p for p in sides if not (p[1] <= b and p[2] <= until and np.allclose(p[0], base))]
        assert len(a.sides) == len(want) + 1
        assert all(g is w for g, w in zip(a.sides, want))
        assert a.sides[-1][1] == b and a.sides[-1][2] == until


# ------------------------------------------------------------------ the QP's unconstrained test
def test_qp2_unconstrained_minimiser_within_the_tolerance_same_as_enumeration():
    """Rows through the unconstrained minimiser u0, moved by ± a fraction of the feasibility
    tolerance tol·max(1, |g|): u0 is taken or refused exactly as the enumeration does (the walk tests
    u0 against g first and computes a bound only for a row that g refuses)."""
    from setsynth.runtime import qp
    rng = np.random.default_rng(12)
    taken = refused = 0
    for _ in range(3000):
        M = rng.normal(size=(2, 2))
        Q = M @ M.T + 0.1 * np.eye(2)
        q = rng.normal(size=2) * 5
        u0 = -np.linalg.solve(Q, q)
        m = int(rng.integers(2, 20))
        G = rng.normal(size=(m, 2)) * 10.0 ** rng.integers(-1, 2)
        g = G @ u0 + rng.uniform(0.01, 1.0, m)
        k = rng.integers(m)
        gk = float(G[k] @ u0) * (1.0 + rng.choice([0.0, 1e-17]))
        g[k] = gk - rng.choice([-1.0, 1.0]) * rng.choice([0.5, 0.999, 1.001, 2.0]) * qp.FEAS_TOL * max(1.0, abs(gk))
        want = qp._qp2_small(Q, q, G.tolist(), g.tolist(), qp.FEAS_TOL)
        got = qp._qp2_walk(Q, q, G, g, qp.FEAS_TOL)
        assert got == want
        if want is not None and np.allclose(want, u0, rtol=0, atol=1e-12):
            taken += 1
        else:
            refused += 1
    assert taken > 300 and refused > 300


def test_le_all_same_as_numpy():
    from setsynth.runtime.qp import le_all
    rng = np.random.default_rng(13)
    for _ in range(3000):
        k = int(rng.integers(0, 12))
        a = rng.normal(size=k)
        b = a + rng.choice([-1e-300, 0.0, 1e-12, 1.0], size=k)
        if k and rng.random() < 0.2:
            (a if rng.random() < 0.5 else b)[rng.integers(k)] = rng.choice([np.nan, np.inf, -np.inf])
        assert le_all(a, b) is bool((a <= b).all())


def test_index_of_same_as_the_formula(reference):
    from setsynth.runtime.families import load_runtime_families
    cors, _, _ = load_runtime_families(reference.path, reference.scenario)
    cor = cors[0]
    rng = np.random.default_rng(14)
    c = np.asarray(cor.centers[0], float)
    n = len(c)
    seen = set()
    for tol in (1e-9, 1e-9, 0.0, 1e-3, 1e-9):
        for _ in range(300):
            x = c + rng.normal(size=n) * rng.choice([0.01, 0.5, 3.0])
            H, h = cor.sets[int(rng.integers(len(cor.sets)))]
            if rng.random() < 0.3:                    # onto a facet of a set: h_i − H_i x of about tol
                i = int(rng.integers(len(h)))
                x = x + (h[i] - H[i] @ x - rng.choice([0.5, 2.0]) * tol) * H[i] / (H[i] @ H[i])
            want = next((j for j, (H, h) in enumerate(cor.sets) if (H @ x <= h + tol).all()), -1)
            assert cor.index_of(x, tol) == want
            seen.add(want)
    assert -1 in seen and len(seen) > 2


def test_qconst_by_identity_only_for_the_same_constant_object():
    from setsynth.runtime import qp
    rng = np.random.default_rng(15)
    Qs = []
    for _ in range(6):
        M = rng.normal(size=(2, 2))
        Q = M @ M.T + np.eye(2)
        Q.setflags(write=False)
        Qs.append(Q)
    for _ in range(3):                                # read-only ones in turn: each its own constants
        for Q in Qs:
            assert qp._qconst(Q) == qp._qconst(np.array(Q))
    W = np.array(Qs[0])                               # a writable one changed in place: never stale
    qp._qconst(W)
    W[0, 0] += 1.0
    assert qp._qconst(W) == qp._qconst(np.array(W)) != qp._qconst(Qs[0])
