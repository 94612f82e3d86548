"""DAQP as the runtime's QP solver (issue 9): agreement with OSQP, the counted OSQP fallback, the
exact acceptance check; the platoon step against an independent cvxpy formulation; the fast
geometry paths against their plain forms, bit for bit."""
import numpy as np
import pytest

from setsynth.runtime import smallqp
from setsynth.runtime.smallqp import DenseQP, qp_counts, reset_counts, solve_qp, use_solver


def random_qp(seed, n, k):
    """A strictly convex QP with a strictly feasible point (so it is feasible)."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    Q = M @ M.T + 0.1 * np.eye(n)
    q = rng.normal(size=n) * 3
    G = rng.normal(size=(k, n))
    g = G @ rng.normal(size=n) + rng.uniform(0.01, 1.0, size=k)
    return Q, q, G, g


CASES = [(n, k, seed) for n in (2, 4, 6) for k in (6, 30, 60) for seed in range(4)]


def test_cases_are_constrained():
    """Most cases have their unconstrained minimiser outside (active rows at the optimum)."""
    out = [np.any(G @ -np.linalg.solve(Q, q) > g) for Q, q, G, g in (random_qp([n, k, s], n, k)
                                                                       for n, k, s in CASES)]
    assert np.mean(out) > 0.8


@pytest.mark.parametrize("n, k, seed", CASES)
def test_daqp_and_osqp_agree_on_feasible_problems(n, k, seed):
    Q, q, G, g = random_qp([n, k, seed], n, k)
    reset_counts()
    with use_solver("daqp"):
        zd, zd2 = solve_qp(Q, q, G, g), DenseQP(n).solve(Q, q, G, g)
    assert qp_counts() == {"daqp": 2}
    with use_solver("osqp"):
        zo, zo2 = solve_qp(Q, q, G, g), DenseQP(n).solve(Q, q, G, g)
    assert qp_counts() == {"daqp": 2, "osqp": 2}
    for z in (zd, zd2, zo, zo2):
        assert z is not None and np.all(G @ z <= g)           # the exact check, no tolerance
    np.testing.assert_allclose(zd, zo, atol=1e-6)
    np.testing.assert_allclose(zd2, zo2, atol=1e-6)
    np.testing.assert_array_equal(zd, zd2)                    # DAQP is stateless: same answer


@pytest.mark.parametrize("seed", range(6))
def test_infeasible_problem_is_none_on_both(seed):
    Q, q, G, g = random_qp(seed, 3, 20)
    e = np.eye(3)[0]
    G, g = np.vstack([G, e, -e]), np.r_[g, -1.0, -1.0]         # x_0 <= −1 and x_0 >= 1
    reset_counts()
    assert solve_qp(Q, q, G, g) is None and DenseQP(3).solve(Q, q, G, g) is None
    assert qp_counts() == {"daqp_infeasible": 2}               # proved infeasible: no fallback
    with use_solver("osqp"):
        assert solve_qp(Q, q, G, g) is None and DenseQP(3).solve(Q, q, G, g) is None
    assert qp_counts()["osqp_none"] == 2


def test_forced_daqp_failure_goes_through_osqp_and_is_counted(monkeypatch):
    Q, q, G, g = random_qp(7, 4, 30)
    with use_solver("osqp"):
        zo = solve_qp(Q, q, G, g)
    monkeypatch.setitem(smallqp.DAQP_SETTINGS, "iter_limit", 1)    # DAQP stops at its iteration limit
    assert smallqp.daqp_solve(Q, q, G, g - smallqp.TIGHTEN)[1] == "failed"
    reset_counts()
    z, z2 = solve_qp(Q, q, G, g), DenseQP(4).solve(Q, q, G, g)
    assert qp_counts() == {"fallback": 2}
    for x in (z, z2):
        assert x is not None and np.all(G @ x <= g)
        np.testing.assert_allclose(x, zo, atol=1e-9)


def test_an_answer_failing_the_exact_check_is_never_returned(monkeypatch):
    """DAQP's "optimum" moved across a row: the OSQP fallback answers; if OSQP's answer also
    violates a row, the result is None (no move), counted as such."""
    Q, q, G, g = random_qp(3, 4, 30)
    good = solve_qp(Q, q, G, g)
    i = int(np.argmax(G @ good - g))                            # an active row
    step = 1e-6 * G[i] / np.linalg.norm(G[i]) ** 2              # past the row by 1e-6 − TIGHTEN
    real = smallqp.daqp_solve
    monkeypatch.setattr(smallqp, "daqp_solve", lambda *a: (real(*a)[0] + step, "optimal"))
    reset_counts()
    z = solve_qp(Q, q, G, g)
    assert qp_counts() == {"fallback": 1} and z is not None and np.all(G @ z <= g)
    monkeypatch.setattr(smallqp, "_osqp_once", lambda *a, **k: good + step)
    reset_counts()
    assert solve_qp(Q, q, G, g) is None
    assert qp_counts() == {"fallback": 1, "fallback_none": 1}


def test_daqp_honours_rows_violated_by_a_hair():
    """A row violated by 0.5 µm at the unconstrained optimum: DAQP's primal tolerance is far below
    TIGHTEN, so DAQP itself meets the row (with its default, 1e-6, it would not, and every such
    answer would go to the fallback)."""
    Q, q = np.eye(3), np.zeros(3)
    G, g = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), np.array([-5e-7, 1.0])
    reset_counts()
    z = solve_qp(Q, q, G, g)
    assert qp_counts() == {"daqp": 1} and z[0] >= 5e-7


def test_use_solver_rejects_unknown_names():
    with pytest.raises(ValueError, match="unknown QP solver"):
        with use_solver("quadprog"):
            pass
    assert smallqp.primary_solver() == "daqp"


# ------------------------------------------------------------------ the runtime's problems
@pytest.fixture(scope="module")
def captured(reference):
    """Platoon and follower-DMPC problems as met in the reference mission (first 320 steps)."""
    from setsynth.runtime import controllers, dmpc
    from setsynth.runtime.simulator import simulate
    plat, mpc = [], []
    p_move, m_solve = controllers.PlatoonStep.move, dmpc.FollowerDMPC.solve

    def p_rec(self, x, j, rows, qp=None):
        out = p_move(self, x, j, rows, qp)
        plat.append((self, x.copy(), j, rows, out))
        return out

    def m_rec(self, x, pbar_prev, slots, free_options, sep):
        out = m_solve(self, x, pbar_prev, slots, free_options, sep)
        mpc.append((self, x.copy(), pbar_prev.copy(), np.array(slots), free_options, sep, out))
        return out

    controllers.PlatoonStep.move, dmpc.FollowerDMPC.solve = p_rec, m_rec
    try:
        simulate(reference.scenario, reference, seed=0, steps=320)
    finally:
        controllers.PlatoonStep.move, dmpc.FollowerDMPC.solve = p_move, m_solve
    return plat, mpc


def test_platoon_step_matches_cvxpy(captured):
    """The coupled DRHC-LF step (docs §5) written out independently in cvxpy, on the same data."""
    import cvxpy as cp
    plat, _ = captured
    assert len(plat) >= 30
    rng = np.random.default_rng(0)
    solved = 0
    for i in rng.choice(len(plat), 30, replace=False):
        st, x, j, (Gr, gr), out = plat[i]
        tb, m, c = st.tube, st.tube.m, st.c
        k = max(j - 1, 0)
        H, h = c.tightened[k]
        u, r = cp.Variable(2), cp.Variable(2)
        xn = m.A @ x + m.B @ u
        A, b = c.region
        cons = [cp.abs(u) <= m.u_box - 1e-7, H @ xn <= h - 1e-7,
                tb.H0 @ (xn - tb.S @ r) <= tb.h0 - tb.h_dist - 1e-7,
                A @ r <= b - tb.shape.support(A) - 1e-6 - 1e-7, Gr @ r <= gr - 1e-7]
        L = np.linalg.cholesky(c.shape_inv[k])
        pr = cp.Problem(cp.Minimize(cp.sum_squares(L.T @ (xn - c.centers[k])) + 0.1 * cp.sum_squares(r - m.P @ xn)),
                        cons)
        pr.solve(solver="CLARABEL")
        if out is None:
            assert pr.status != "optimal"
            continue
        assert pr.status == "optimal"
        uu, rr = out
        xo = m.A @ x + m.B @ uu
        mine = (xo - c.centers[k]) @ c.shape_inv[k] @ (xo - c.centers[k]) + 0.1 * np.sum((rr - m.P @ xo) ** 2)
        assert abs(mine - pr.value) <= 1e-6 * max(1.0, abs(pr.value)), (mine, pr.value)
        solved += 1
    assert solved >= 10


def test_dmpc_daqp_osqp_and_forced_fallback_agree(captured, monkeypatch):
    """Follower DMPC: DAQP (default) against OSQP as the primary solver, and with DAQP forced to
    fail (every solve then goes through the OSQP fallback, counted; none is answered by DAQP)."""
    _, mpc = captured
    assert len(mpc) >= 20
    rng = np.random.default_rng(2)
    picks = rng.choice(len(mpc), 20, replace=False)
    compared = 0
    for i in picks:
        st, x, pprev, slots, options, sep, out = mpc[i]
        with use_solver("osqp"):
            ref = st.solve(x, pprev, slots, options, sep)
        if out is None or ref is None:
            continue
        np.testing.assert_allclose(out[1], ref[1], atol=1e-5)     # p̄
        np.testing.assert_allclose(out[0], ref[0], atol=1e-5)     # u_0
        compared += 1
    assert compared >= 10
    from setsynth.runtime import dmpc
    monkeypatch.setattr(dmpc, "daqp_solve", lambda *a: (None, "failed"))     # DAQP: numerical trouble
    reset_counts()
    forced = 0
    for i in picks:
        st, x, pprev, slots, options, sep, out = mpc[i]
        res = st.solve(x, pprev, slots, options, sep)
        if out is not None and res is not None:
            np.testing.assert_allclose(res[1], out[1], atol=1e-5)
            forced += 1
    c = qp_counts()
    assert forced >= 10 and c.get("fallback", 0) >= forced and "daqp" not in c


# ------------------------------------------------------------------ fast geometry, same bits
def _closest_point_plain(poly, p):
    """The vectorised form of the 2-D closest point (the runtime's before issue 9)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    e = b - a
    t = np.clip(np.sum((p - a) * e, axis=1) / np.sum(e * e, axis=1), 0.0, 1.0)
    q = a + t[:, None] * e
    k = int(np.argmin(np.sum((q - p) ** 2, axis=1)))
    cross = e[:, 0] * (p[1] - a[:, 1]) - e[:, 1] * (p[0] - a[:, 0])
    return q[k], bool(np.all(cross >= 0))


def _polygons(rng, count):
    from scipy.spatial import ConvexHull
    out = []
    for _ in range(count):
        P = rng.normal(size=(int(rng.integers(3, 12)), 2)) * rng.uniform(0.5, 5) + rng.normal(size=2) * 5
        out.append(np.ascontiguousarray(P[ConvexHull(P).vertices]))      # CCW
    return out


def test_closest_point_same_bits_as_the_vectorised_form():
    from setsynth.runtime.modes import closest_point
    rng = np.random.default_rng(5)
    n_in = 0
    for poly in _polygons(rng, 40):
        for p in list(rng.normal(size=(20, 2)) * 8) + list(poly) + list(0.5 * (poly + np.roll(poly, 1, axis=0))):
            q, inside = closest_point(poly, p)
            q0, inside0 = _closest_point_plain(poly, p)
            assert inside == inside0 and np.array_equal(q, q0)
            n_in += inside
    assert n_in > 50                                             # inside and outside both exercised


def test_segment_test_same_verdict_as_point_by_point():
    from setsynth.runtime.modes import segment_clear_2d
    rng = np.random.default_rng(6)
    verdicts = []
    for poly in _polygons(rng, 30):
        for _ in range(10):
            a, b = rng.normal(size=2) * 10, rng.normal(size=2) * 10
            P = a + np.linspace(0.0, 1.0, int(rng.integers(2, 60)))[:, None] * (b - a)
            rho = float(rng.uniform(0.1, 2.0))
            plain = True
            for p in P:
                q, inside = _closest_point_plain(poly, p)
                if inside or np.linalg.norm(q - p) < rho:
                    plain = False
                    break
            assert segment_clear_2d(poly, P, rho) == plain
            verdicts.append(plain)
    assert 0.2 < np.mean(verdicts) < 0.8


@pytest.mark.parametrize("dim", [2, 3])
def test_obstacle_row_same_as_all_candidates_at_once(dim):
    from setsynth.runtime.obstacles import best_direction, facet_normals, obstacle_row
    from setsynth.runtime.separation import Shape
    rng = np.random.default_rng(dim)
    S = Shape(np.array([s for s in np.ndindex(*(2,) * dim)], float) * 2 - 1)     # a box tube
    for _ in range(20):
        P = rng.normal(size=(8, dim)) * 2 + rng.normal(size=dim) * 3
        if dim == 2:
            from scipy.spatial import ConvexHull
            P = np.ascontiguousarray(P[ConvexHull(P).vertices])
        Nf = facet_normals(P)
        for _ in range(5):
            r = rng.normal(size=dim) * 10
            v = rng.normal(size=dim)
            v /= np.linalg.norm(v)
            W = [Nf, S.W, v[None]]
            if dim == 3:
                nb = best_direction(P, S.hull_vertices, r)
                if nb is not None:
                    W.append(nb[None])
            W = np.vstack(W)
            off = np.max(W @ P.T, axis=1) + S.support(-W)
            k = int(np.argmax(W @ r - off))
            n, o = obstacle_row(P, Nf, S, r, v)
            # the same candidate; its offset to rounding (BLAS may order a dot product differently)
            assert np.array_equal(n, W[k]) and abs(o - float(off[k])) <= 1e-12 * max(1.0, abs(float(off[k])))


def test_dmpc_exact_check_refuses_each_violation(captured):
    """The DMPC answer check: inputs outside U, a free-space/separation row, a prediction outside its
    tightened moving set, row (13) — each alone makes the answer unusable."""
    _, mpc = captured
    st, x, pprev, slots, options, sep, out = next(c for c in mpc if c[-1] is not None)
    nm = st.N * st.m.B.shape[1]
    with use_solver("osqp"):
        st.solve(x, pprev, slots, options, sep)                  # a checked OSQP answer …
    z = None
    for Gf, gf in options:
        Ge, ge = np.vstack([Gf, sep[0]]), np.concatenate([gf, sep[1]])
        lin = st._Lx @ x - st._Ls @ slots[: st.N].ravel()
        lin[nm:] -= 2 * st.w * slots[-1]
        uf = np.concatenate([st._ub, st._hfix - st._H0Phi @ x, st._h0 - st._HS @ pprev])
        z = st._osqp(lin, st._lf, uf, Ge, ge)
        if st._check(x, z, Ge, ge, pprev) is not None:
            break
    assert z is not None and st._check(x, z, Ge, ge, pprev) is not None  # … passes the check
    bad_u = z.copy()
    bad_u[0] = st.m.u_box[0] * (1 + 1e-12) + 1e-12
    assert st._check(x, bad_u, Ge, ge, pprev) is None
    i = int(np.argmax(Ge @ z[nm:] - ge))
    bad_row = z.copy()
    bad_row[nm:] += (ge[i] - Ge[i] @ z[nm:] + 1e-9) * Ge[i] / (Ge[i] @ Ge[i])
    assert st._check(x, bad_row, Ge, ge, pprev) is None
    none = (np.zeros((0, len(pprev))), np.zeros(0))
    far = z.copy()
    far[nm:] += 50.0                                            # p̄ far from every prediction
    assert st._check(x, z, *none, pprev) is not None and st._check(x, far, *none, pprev) is None
    # (13) x̄_{t−1} ∈ x̄ ⊕ Ξ_0: the previous reference enters no other row, so moving it alone fails
    # this row alone: far from p̄, and just past the boundary along the ray from p̄ through it
    assert st._check(x, z, Ge, ge, pprev + 50.0) is None
    pbar, v = z[nm:], pprev - z[nm:]
    HSv = st._HS @ v
    edge = float(np.min(st._h0[HSv > 0] / HSv[HSv > 0]))         # p̄ + edge·v on the boundary
    assert edge > 1.0                                           # pprev inside, with room
    assert st._check(x, z, Ge, ge, pbar + edge * (1 - 1e-8) * v) is not None
    assert st._check(x, z, Ge, ge, pbar + edge * (1 + 1e-8) * v) is None
