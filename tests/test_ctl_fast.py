"""Issue 9: the controllers' per-call overhead made smaller without changing a bit of any run.

The controllers call ``ndarray.dot`` where they called ``@`` (numpy's matmul ufunc costs ~0.5–1 µs
more per call on these tiny arrays). Both reach the same BLAS kernels (gemv, gemm, dot) for the
shapes and memory layouts the controllers use, so the values are the same bits — but that is a
property of numpy's dispatch, not of arithmetic (a matrix–vector product here is not the Python
``a·x + b·y``: the kernels fuse multiply–adds, and which rows are fused depends on a row's position
in the matrix). It is checked here on random data in those layouts, and each controller is checked
against its formula as written before, with ``@``. The runs themselves are checked by the run
hashes (tests/test_batch.py, benchmarks/scale.py).
"""
import numpy as np
import pytest

from setsynth.runtime import families
from setsynth.runtime.qp import FEAS_TOL, SMALL, _qp2_walk, le_all
from setsynth.runtime.separation import motion_bounds
from setsynth.runtime.smallqp import TIGHTEN


@pytest.fixture(scope="module")
def perturbed(team):
    """The team's controllers on a model, gain, tube rows and corridor shapes with every entry
    perturbed by ~1e-3 (the reference's have power-of-two entries and decoupled axes: products
    with them are exact sums of two terms, whatever the kernel, so they alone could not tell two
    formulas apart)."""
    from copy import copy

    from setsynth.runtime.controllers import Governor, Model, PlatoonStep, Tube
    from setsynth.runtime.dmpc import FollowerDMPC
    rng = np.random.default_rng(99)
    m = team.model

    def jig(a):
        return np.ascontiguousarray(a * (1 + 1e-3 * rng.uniform(-1, 1, size=np.shape(a)))
                                    + 1e-3 * rng.uniform(-1, 1, size=np.shape(a)))
    model = Model(jig(m.A), jig(m.B), m.Bd, m.u_box, m.d_box, m.dim, m.arena_lo, m.arena_hi, m.velocity_box, m.Ts)
    tb = Tube(model, jig(team.tube.K), (jig(team.tube.H0), team.tube.h0), team.tube.vertices)
    view = copy(team)
    view.model, view.tube, view.governor = model, tb, Governor(tb)
    cor = copy(team.corridors[0])
    cor.shape_inv = np.array([jig(P) for P in cor.shape_inv])
    view.platoon = [PlatoonStep(tb, cor)]
    view.dmpc = lambda N: FollowerDMPC(model, tb, N)
    return view


@pytest.fixture(params=["team", "perturbed"])
def ctl(request, team, perturbed):
    return team if request.param == "team" else perturbed


def _same(a, b):
    return (a is None and b is None) or (a is not None and b is not None and
                                         np.asarray(a).tobytes() == np.asarray(b).tobytes())


# ------------------------------------------------------------------ the assumption itself
@pytest.mark.parametrize("layout", ["C", "F", "rows", "cols"])
def test_dot_same_bits_as_matmul(layout):
    """Matrix–vector, vector–matrix, matrix–matrix (a few rows times a transposed matrix, as the
    DMPC's check) and vector–vector products: ``.dot`` gives ``@``'s bits."""
    rng = np.random.default_rng(11)
    for _ in range(1500):
        k, n = int(rng.integers(1, 48)), int(rng.choice([2, 3, 4, 6, 8]))
        M = rng.normal(size=(k, n)) * 10.0 ** rng.integers(-3, 3)
        if layout == "F":
            M = np.asfortranarray(M)
        elif layout == "rows":                      # a view of every other row
            M = np.repeat(M, 2, axis=0)[::2]
        elif layout == "cols":                      # a view of the first columns
            M = np.hstack([M, M])[:, :n]
        v, w = rng.normal(size=n) * 50, rng.normal(size=k)
        X = rng.normal(size=(int(rng.integers(1, 5)), k))
        assert (M @ v).tobytes() == M.dot(v).tobytes()
        assert float(w @ w) == float(w.dot(w))
        P = X.T @ X                                     # the DMPC's cost between pieces, left to right
        assert float(0.5 * w @ P @ w) == float((0.5 * w).dot(P).dot(w))
        if layout in ("C", "F"):
            # the transpose of a strided view, a vector or a few rows times a strided view: numpy's
            # two dispatches differ; the same bits only on contiguous matrices (C or Fortran order),
            # which is all the controllers give .dot (test_controller_arrays_contiguous)
            assert (M.T @ w).tobytes() == M.T.dot(w).tobytes()
            assert (w @ M).tobytes() == w.dot(M).tobytes()
            assert (X @ M).tobytes() == X.dot(M).tobytes()


def _contiguous(a):
    return a.flags.c_contiguous or a.flags.f_contiguous


@pytest.fixture(scope="module")
def team3d(tmp_path_factory):
    """The 3-D window mission's team (data/window3d.yaml)."""
    from conftest import DATA
    from setsynth.pipeline import build
    from setsynth.runtime.families import load_runtime_families
    from setsynth.runtime.team import Team
    f = build(DATA / "window3d.yaml", tmp_path_factory.mktemp("w3") / "w3.h5", progress=None)
    cors, grid, _ = load_runtime_families(f.path, f.scenario)
    return Team(f.scenario, cors, grid)


@pytest.fixture(scope="module")
def mixed_views(reference, tmp_path_factory):
    """The mixed team's (data/mixed.yaml, two types) view of each type: per-type model, tube,
    governor, platoon steps and families (``Team.view``)."""
    from conftest import DATA
    from setsynth.family_types import Families
    from setsynth.pipeline import build_type
    from setsynth.runtime.families import load_runtime_families, load_runtime_types
    from setsynth.runtime.team import Team
    from setsynth.scenario import load_scenario
    from setsynth.store import write_families
    sc = load_scenario(DATA / "mixed.yaml")
    out = tmp_path_factory.mktemp("mixed") / "mixed.h5"
    write_families(out, Families(sc, reference.corridors, reference.grid, out, False, {},
                                 {"heavy": build_type(sc, "heavy")}))
    cors, grid, _ = load_runtime_families(out, sc)
    team = Team(sc, cors, grid, load_runtime_types(out, sc))
    views = {team.type_of(u): team.view(u) for u in team.initial_order}
    assert team.heterogeneous and len(views) == 2
    return list(views.values())


@pytest.mark.parametrize("which", ["team", "team3d", "mixed0", "mixed1"])
def test_controller_arrays_contiguous(which, request):
    """Every matrix the controllers multiply by ``.dot`` is C- or Fortran-contiguous (then
    test_dot_same_bits_as_matmul applies): the tube's, the model's, the DMPC's constants, the
    platoon step's parts, the corridors' sets and regions, the obstacle candidates — of the 2-D
    reference team, of a 3-D one and of each type of a heterogeneous one (data/mixed.yaml; strided
    inner dimensions would give other bits)."""
    from setsynth.runtime.obstacles import _fixed_candidates
    if which.startswith("mixed"):
        team = request.getfixturevalue("mixed_views")[int(which[-1])]
    else:
        team = request.getfixturevalue(which)
    tb, m = team.tube, team.model
    arrays = [tb.H0, tb.K, tb.S, m.A, tb.arena_piece()[0]]
    for N in (1, 2, 3):
        st = team.dmpc(N)
        arrays += [st._Lx, st._Ls, st._HS, st._H0Phi, st._PhiS, st._GamS, st._S, st.Pq, st._H0T]
    for ps in team.platoon:
        arrays += list(ps._parts(0)[:5])
    for cor in team.corridors:
        arrays += [H for H, _ in cor.sets] + [cor.region[0], tb.region_rows(cor.region)[0]]
        cor.index_of(cor.centers[0])                      # (its stacked rows, made on first use)
        arrays.append(cor._htol[3][0])
    for k, ob in enumerate(team.obstacles):
        W0, _, M = _fixed_candidates(np.asarray(ob, float), team.ob_normals[k], team.shape)
        arrays += [W0, M]
    assert len(arrays) > 30 and all(_contiguous(np.asarray(a)) for a in arrays)


# ------------------------------------------------------------------ the controllers, old formulas
def _old_governor(gov, x, r_prev, target, free_options, rows):
    """Governor.move (2-D) as written before (main 51d1660), with ``@``."""
    tb = gov.tube
    Gr, gr = rows
    nh = len(tb.h0)
    nb = nh + len(gr)
    best, best_cost = None, np.inf
    hx = tb.h0 - tb.H0 @ x
    one = len(free_options) == 1
    target = np.asarray(target, float)
    (t0, t1), (p0, p1) = target.tolist(), r_prev.tolist()
    q2 = (-2 * (t0 - p0), -2 * (t1 - p1))
    for G, g in free_options:
        GG = np.empty((nb + len(g), 2))
        GG[:nh] = -tb.HS
        GG[nh:nb] = Gr
        GG[nb:] = G
        gg = np.concatenate([hx, gr, g])
        gz = gg - GG @ r_prev
        gz -= TIGHTEN
        assert len(gz) <= SMALL
        z = _qp2_walk(2 * np.eye(2), q2, GG, gz, FEAS_TOL)
        if z is None:
            continue
        r = np.array([p0 + z[0], p1 + z[1]])
        if not le_all(GG @ r, gg):
            continue
        if one:
            return r
        e = r - target
        cost = float(e @ e)
        if cost < best_cost:
            best, best_cost = r, cost
    return best


def _problems(team, seed, n=300):
    """Random governor / DMPC inputs near the team's starts: the state near the reference, the
    motion rows, a few separation rows through the neighbourhood, one or two free-space pieces."""
    rng = np.random.default_rng(seed)
    tb = team.tube
    d, nx = team.model.dim, team.model.A.shape[0]
    starts = [np.asarray(p, float) for p in team.starts.values()]
    Ga, ga = tb.arena_piece()
    for s in range(n):
        r = starts[s % len(starts)] + rng.normal(size=d) * 2.0
        x = np.r_[r + rng.normal(size=d) * 0.05, rng.normal(size=nx - d) * 0.05]
        k = int(rng.integers(0, 6))
        Gs = rng.normal(size=(k, d))
        Gs /= np.linalg.norm(Gs, axis=1, keepdims=True)
        gs = Gs @ r + rng.uniform(-0.2, 1.0, size=k)
        Gm, gm = motion_bounds(r, team.delta)
        rows = (np.concatenate([Gs, Gm]), np.array(gs.tolist() + gm, float))
        target = r + rng.normal(size=d) * rng.choice([0.1, 3.0, 30.0])
        options = [(Ga, ga)]
        if s % 3 == 0:                               # a second piece: the arena and one more row
            a = rng.normal(size=d)
            a /= np.linalg.norm(a)
            options.append((np.vstack([Ga, a]), np.r_[ga, a @ r + rng.uniform(-0.3, 0.5)]))
        slots = r + np.cumsum(rng.normal(size=(3, d)) * 0.3, axis=0)
        yield x, r, target, options, rows, slots


def test_governor_same_bits_as_the_matmul_formula(ctl):
    team = ctl
    seen = set()
    for x, r, target, options, rows, _ in _problems(team, 1):
        want = _old_governor(team.governor, x, r, target, options, rows)
        got = team.governor.move(x, r, target, options, rows)
        assert _same(got, want)
        seen.add((want is None, len(options)))
    assert {(False, 1), (False, 2)} <= seen


def _spy(monkeypatch, module):
    """Record the arrays every DAQP solve of ``module`` is given (bytes), then solve."""
    seen = []
    real = module.daqp_solve

    def spy(*a):
        seen.append(tuple(np.asarray(v).tobytes() for v in a))
        return real(*a)
    monkeypatch.setattr(module, "daqp_solve", spy)
    return seen


def test_hold_and_platoon_same_bits_as_the_matmul_formula(ctl, monkeypatch):
    team = ctl
    from setsynth.runtime import smallqp
    from setsynth.runtime.smallqp import DenseQP
    seen = _spy(monkeypatch, smallqp)
    rng = np.random.default_rng(3)
    tb, m = team.tube, team.model
    d, nu = m.dim, m.B.shape[1]
    ps = team.platoon[0]
    cor = team.corridors[0]
    solved = 0
    for _ in range(200):
        x = rng.normal(size=m.A.shape[0]) * 3
        r = x[:d] + rng.normal(size=d) * 0.1
        assert tb.hold(x, r).tobytes() == (tb.K @ (x - tb.S @ r)).tobytes()
        # the platoon step: its QP data as written before, solved by the same solver
        j = int(rng.integers(0, len(cor.sets)))
        x = np.r_[cor.centers[max(j - 1, 0)][:d] + rng.normal(size=d) * 0.2, rng.normal(size=m.A.shape[0] - d) * 0.05]
        Gm, gm = motion_bounds(x[:d], team.delta)
        rows = (Gm, np.array(gm, float))
        Q, G0, g0, Hx, Lx, Lc = ps._parts(max(j - 1, 0))
        G = np.vstack([G0, np.hstack([np.zeros((len(gm), nu)), Gm])])
        g = np.concatenate([g0 - Hx @ (m.A @ x), rows[1]])
        seen.clear()
        want = DenseQP(nu + d).solve(Q, Lx @ x + Lc, G, g)
        got = ps.move(x, j, rows, DenseQP(nu + d))
        assert len(seen) == 2 and seen[0] == seen[1]          # the QP's data: the same bits
        assert (got is None) == (want is None)
        if want is not None:
            assert got[0].tobytes() == want[:nu].tobytes() and got[1].tobytes() == want[nu:].tobytes()
            solved += 1
    assert solved > 20


def _old_dmpc(st, x, pbar_prev, slots, free_options, sep):
    """FollowerDMPC.solve as written before (main 51d1660), with ``@`` (DAQP answers only)."""
    from setsynth.runtime import smallqp
    daqp_solve = smallqp.daqp_solve
    nm, nf = st._nm, st.n_fixed
    lin = st._Lx @ x - st._Ls @ slots[: st.N].ravel()
    lin[nm:] -= st._2w * slots[-1]
    hsp = st._HS @ pbar_prev
    uf = np.concatenate([st._ub, st._hfix - st._H0Phi @ x, st._h13 - hsp])
    h13 = st._h0 - hsp
    Gs, gs = sep
    best = None
    for Gf, gf in free_options:
        Ge, ge = np.concatenate([Gf, Gs]), np.concatenate([gf, gs])
        A = np.zeros((nf + len(ge), st.nz))
        A[:nf] = st.fixed
        A[nf:, nm:] = Ge
        bu = np.concatenate([uf, ge - 1e-7])
        z, status = daqp_solve(st.Pq, lin, A, bu, np.r_[st._lf, np.full(len(ge), -np.inf)])
        if status != "optimal":
            continue
        pbar = z[nm:]
        ok = (np.isfinite(z).all() and (np.abs(z[:nm]) <= st._ubox).all() and (Ge @ pbar <= ge).all()
              and (-(st._HS @ pbar) <= h13).all())
        X = (st._PhiS @ x + st._GamS @ z).reshape(st.N, -1)
        if not ok or not ((X - st.cg.S @ pbar) @ st._H0T <= st._hcheck).all():
            continue
        if len(free_options) > 1:
            cost = 0.5 * z @ st.Pq @ z + lin @ z
            if best is not None and not cost < best[0]:
                continue
        else:
            cost = None
        best = (cost, z[: st._nu].copy(), z[nm:].copy(), X)
    return None if best is None else best[1:]


@pytest.mark.parametrize("N", [1, 2, 3])
def test_dmpc_same_bits_as_the_matmul_formula(ctl, N, monkeypatch):
    team = ctl
    from setsynth.runtime import dmpc, smallqp
    st = team.dmpc(N)
    solved = 0
    seen = _spy(monkeypatch, dmpc)
    old = _spy(monkeypatch, smallqp)
    for x, r, _, options, rows, slots in _problems(team, 20 + N, n=150):
        c0 = smallqp.qp_counts()
        seen.clear()
        old.clear()
        got = st.solve(x, r, slots, options, rows)
        if smallqp.qp_counts().get("fallback", 0) != c0.get("fallback", 0):
            continue                                # (OSQP's answers: not in the old formula above)
        want = _old_dmpc(st, x, r, slots, options, rows)
        assert seen == old                          # every DAQP solve given the same bits
        assert (got is None) == (want is None)
        if want is not None:
            assert all(a.tobytes() == b.tobytes() for a, b in zip(got, want))
            solved += 1
    assert solved > 30


def test_index_of_same_answer_as_the_matmul_formula(team):
    rng = np.random.default_rng(5)
    for cor in team.corridors:
        found = 0
        C = np.asarray(cor.centers)
        base = C[rng.integers(0, len(C), 400)]
        X = base + rng.normal(size=(400, C.shape[1])) * rng.choice([0.01, 0.3, 3.0], (400, 1))
        for x in X:
            want = next((j for j, (H, h) in enumerate(cor.sets) if (H @ x <= h + 1e-9).all()), -1)
            assert cor.index_of(x) == want
            found += want >= 0
        assert found > 0
    assert families.SCREEN > 0
