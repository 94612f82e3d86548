"""Issue 9, round 6: the controllers' calls made cheaper without changing a bit.

Each new path is checked here against the code it replaces, kept below as ``_ref_*`` (the code of
main 81465ed, verbatim but for its docstrings), bit for bit, on random inputs (ties, degenerate and
parallel rows, empty row sets, pieces that are and are not cached, 2-D and 3-D) and on the inputs of
the reference mission. The run hashes themselves are checked by tests/test_batch.py and
benchmarks/scale.py.
"""
import math
import os
from operator import le as _le

import numpy as np
import pytest

from setsynth.runtime import dmpc as _dmpc
from setsynth.runtime.families import SCREEN
from setsynth.runtime.qp import FEAS_TOL, SMALL, _qp2_walk, le_all, qp2
from setsynth.runtime.smallqp import TIGHTEN, DenseQP, solve_paths, solve_qp


# ------------------------------------------------------------------ the code replaced (main 81465ed)
def _ref_governor_move(self, x, r_prev, target, free_options, rows):
    tb = self.tube
    d = len(r_prev)
    Gr, gr = rows
    nh = len(tb.h0)
    nb = nh + len(gr)
    best, best_cost = None, np.inf
    hx = tb.h0 - tb.H0.dot(x)                       # the same for every piece
    one = len(free_options) == 1                    # then no cost to compare
    target = np.asarray(target, float)
    if d == 2:
        # in z = r − r_prev the problem is centred: q = −2 (target − r_prev), in Python floats
        # (the same two IEEE operations per entry as on arrays)
        (t0, t1), (p0, p1) = target.tolist(), r_prev.tolist()
        q2 = (-2 * (t0 - p0), -2 * (t1 - p1))
    for G, g in free_options:
        # rows on r: x ∈ r̄ ⊕ Ξ_0 (−H0 S r <= h0 − H0 x), the separation and motion rows, the piece
        GG = np.empty((nb + len(g), d))
        GG[:nh] = self._mHS
        GG[nh:nb] = Gr
        GG[nb:] = G
        gg = np.concatenate([hx, gr, g])
        if d == 2:
            # in z = r − r_prev the problem is centred: exact 2-variable QP
            gz = gg - GG.dot(r_prev)
            gz -= TIGHTEN
            if len(gz) <= SMALL:                    # qp2's own path, without its wrapper
                z = _qp2_walk(self._Q2, q2, GG, gz, FEAS_TOL)
                if z is None:
                    continue
                r = np.array([p0 + z[0], p1 + z[1]])     # r_prev + z, entry by entry
            else:
                z = qp2(self._Q2, q2, GG, gz)
                if z is None:
                    continue
                r = r_prev + z
            if not le_all(GG.dot(r), gg):
                continue
            if one:
                return r
            e = r - target
            cost = float(e.dot(e))
        else:
            r = solve_qp(self._Qd, -2 * target, GG, gg)
            if r is None:
                continue
            if one:
                return r
            e = r - target
            cost = float(e @ e)
        if cost < best_cost:
            best, best_cost = r, cost
    return best


def _ref_platoon_move(self, x, j, rows, qp=None):
    m = self.tube.m
    nu = m.B.shape[1]
    Q, G0, g0, Hx, Lx, Lc = self._parts(max(j - 1, 0))
    Gr, gr = rows
    G = np.empty((len(g0) + len(gr), G0.shape[1]))
    G[: len(g0)] = G0
    G[len(g0):, :nu] = 0.0
    G[len(g0):, nu:] = Gr
    g = np.concatenate([g0 - Hx.dot(m.A.dot(x)), gr])
    qp = qp or DenseQP(nu + m.dim)
    z = qp.solve(Q, Lx.dot(x) + Lc, G, g)
    if z is None:
        return None
    return z[:nu], z[nu:]


def _ref_dmpc_check(self, x, z, Ge, ge, pbar_prev, h13=None, Phx=None):
    nm = self._nm
    if z is None or len(z) != self.nz:
        return None
    zl = np.asarray(z, float).tolist()  # finite, and |u| <= u_box entry by entry (exact tests)
    if not all(map(math.isfinite, zl)):
        return None
    for v, b in zip(zl, self._ubox_l):
        if not abs(v) <= b:
            return None
    pbar = z[nm:]
    if not le_all(Ge.dot(pbar), ge):
        return None
    if h13 is None:
        h13 = self._h0 - self._HS.dot(pbar_prev)
    if not le_all(-self._HS.dot(pbar), h13):          # (13)
        return None
    if Phx is None:
        Phx = self._PhiS.dot(x)
    X = (Phx + self._GamS.dot(z)).reshape(self.N, -1)
    # ((X − S p̄) H0ᵀ <= hcheck).all(), entry by entry in row-major order (a NaN fails either way)
    Y = X - self._S.dot(pbar)
    Y = Y.dot(self._H0T) if self._dotT else Y @ self._H0T
    if not all(map(_le, Y.ravel().tolist(), self._hcheck_l)):
        return None
    return X


def _ref_dmpc_solve(self, x, pbar_prev, slots, free_options, sep):
    nm, nf = self._nm, self.n_fixed
    slots = np.asarray(slots, float)
    lin = self._Lx.dot(x) - self._Ls.dot(slots[: self.N].ravel())
    lin[nm:] -= self._2w * slots[-1]            # the last slot given (s_{level−1} when N is capped)
    hsp = self._HS.dot(pbar_prev)               # (13): in the solver's rows and in the check
    uf = np.concatenate([self._ub, self._hfix - self._H0Phi.dot(x), self._h13 - hsp])
    Phx = self._PhiS.dot(x)                     # the check's Φ x, the same for every piece
    h13 = self._h0 - hsp
    lf = self._lf
    Gs, gs = sep
    best = None
    for Gf, gf in free_options:
        Ge = np.concatenate([Gf, Gs])
        ge = np.concatenate([gf, gs])

        def daqp_once(Ge=Ge, ge=ge):
            k = len(ge)
            A, bu = self._work(k)               # the fixed rows and zeros stay as set up
            A[nf:, nm:] = Ge
            bu[:nf] = uf
            np.subtract(ge, 1e-7, out=bu[nf:])
            return _dmpc.daqp_solve(self.Pq, lin, A, bu, self._lower(k))

        def check(z, Ge=Ge, ge=ge):
            X = _ref_dmpc_check(self, x, z, Ge, ge, pbar_prev, h13, Phx)
            return None if X is None else (z, X)

        out = solve_paths(daqp_once, lambda Ge=Ge, ge=ge: self._osqp(lin, lf, uf, Ge, ge), check)
        if out is None:
            continue
        z, X = out
        if len(free_options) > 1:               # the cost only decides between pieces
            cost = (0.5 * z).dot(self.Pq).dot(z) + lin.dot(z)     # 0.5 * z @ Pq @ z (Pq: C-contiguous)
            if best is not None and not cost < best[0]:
                continue
        else:
            cost = None
        best = (cost, z[: self._nu].copy(), z[nm:].copy(), X)
    return None if best is None else best[1:]


def _ref_index_of(self, x, tol: float = 1e-9) -> int:
    sets = self.sets
    hit = getattr(self, "_htol_ref", None)
    if hit is None or hit[0] != tol or hit[1] is not sets or len(hit[2]) != len(sets):
        hit = self._htol_ref = (tol, sets, [(H, h, h + tol) for H, h in sets], _ref_screen(sets, tol))
    x = np.asarray(x, float)
    if hit[3] is None:
        out = [False] * len(sets)
    else:
        Hall, lim, scale, starts = hit[3]
        xm = max(map(abs, x.tolist()))                          # ‖x‖_∞ (NaN: no set is skipped)
        out = np.logical_or.reduceat(Hall.dot(x) > lim + scale * xm, starts).tolist()
    for j, (H, _, ht) in enumerate(hit[2]):
        if not out[j] and le_all(H.dot(x), ht):     # (ndarray.dot: @'s bits)
            return j
    return -1


def _ref_screen(sets, tol):
    if not sets or any(len(h) == 0 for _, h in sets):
        return None
    H = np.vstack([H for H, _ in sets])
    ht = np.concatenate([h + tol for _, h in sets])
    starts = np.cumsum([0] + [len(h) for _, h in sets[:-1]])
    out = (H, ht + SCREEN * np.abs(ht), SCREEN * np.abs(H).sum(axis=1), starts)
    for a in out:
        a.setflags(write=False)
    return out


# ------------------------------------------------------------------ helpers and fixtures
from test_ctl_fast import _problems, perturbed, team3d  # noqa: E402,F401  (the fixtures, re-used)


@pytest.fixture(params=["team", "perturbed", "team3d"])
def ctl(request):
    return request.getfixturevalue(request.param)


def _bits(v):
    """Everything about a value that a run could see: dtype, shape and bytes of arrays, floats' bytes."""
    if v is None:
        return None
    if isinstance(v, np.ndarray):
        return ("a", v.dtype.str, v.shape, v.tobytes())
    if isinstance(v, (tuple, list)):
        return tuple(_bits(e) for e in v)
    if isinstance(v, float):
        return ("f", np.float64(v).tobytes())
    return v


def _ro(a):
    """A read-only copy owning its data (as the tube's cached pieces are)."""
    a = np.array(a, float)
    a.setflags(write=False)
    return a


def _gov_inputs(team, seed, n=250):
    """Governor inputs: test_ctl_fast's random problems, with their pieces as given, as read-only
    arrays owning their data (cached pieces), the tube's own cached pieces, and no separation rows."""
    rng = np.random.default_rng(seed)
    tb = team.tube
    for s, (x, r, target, options, rows, _) in enumerate(_problems(team, seed, n)):
        kind = s % 4
        if kind == 1:
            options = [(_ro(G), _ro(g)) for G, g in options]
        elif kind == 2:
            options = [tb.arena_piece()] + [tb.region_piece(c.region) for c in team.corridors[:2]]
        elif kind == 3:
            d = len(r)
            Gm, gm = rows[0][-2 * d:], rows[1][-2 * d:]
            rows = (np.array(Gm), np.array(gm))             # the motion rows alone
            if rng.random() < 0.3:
                rows = (np.zeros((0, d)), np.zeros(0))      # no rows at all
        yield x, r, target, options, rows


# ------------------------------------------------------------------ the governor and its walk
def test_governor_same_bits_as_before(ctl):
    from collections import Counter

    from setsynth.runtime import qp
    seen: Counter = Counter()
    for seed in (1, 2):
        for x, r, target, options, rows in _gov_inputs(ctl, seed):
            c0 = qp.COUNTS.copy()
            want = _ref_governor_move(ctl.governor, x, r, target, options, rows)
            c1 = qp.COUNTS.copy()
            got = ctl.governor.move(x, r, target, options, rows)
            assert _bits(got) == _bits(want)
            assert qp.COUNTS - c1 == c1 - c0                 # the same paths counted
            seen[(want is None, len(options) > 1)] += 1
    assert seen[(False, False)] > 50 and seen[(False, True)] > 50 and seen[(True, False)] + seen[(True, True)] > 0


def _walk_problems():
    from test_ctl_fast4 import _problems as p4
    for Q, q, G, g in p4():
        yield Q, np.asarray(q, float), np.ascontiguousarray(G, float), np.ascontiguousarray(g, float)


@pytest.mark.parametrize("where", ["python", "at the budget", "kernel"])
def test_walk2_same_as_the_dispatcher(where, monkeypatch):
    """qp._walk2 (the governor's entry) against qp._qp2_walk on the same arrays: the same answer,
    the same paths counted, the same calls counted towards the budget."""
    from setsynth.runtime import kernels, qp
    if where == "kernel" and (os.environ.get("SETSYNTH_JIT", "1") == "0" or not kernels.enabled()):
        pytest.skip("numba not available or disabled")
    n = 0
    for Q, q, G, g in _walk_problems():
        for tol in (FEAS_TOL, 0.0):
            walked = {"python": 0, "at the budget": qp.WALK_BUDGET - 2, "kernel": 0}[where]
            monkeypatch.setattr(kernels, "_USED", where == "kernel")
            monkeypatch.setattr(qp, "_walked", walked)
            c0 = qp.COUNTS.copy()
            want = _qp2_walk(Q, q, G, g, tol)
            c1, w1 = qp.COUNTS.copy(), qp._walked
            monkeypatch.setattr(kernels, "_USED", where == "kernel")
            monkeypatch.setattr(qp, "_walked", walked)
            q0, q1 = q.tolist()
            got = qp._walk2(qp._qconst(Q), Q, q0, q1, G, g, tol)
            assert _bits(got) == _bits(want) and type(got) is type(want)
            assert qp.COUNTS - c1 == c1 - c0 and qp._walked == w1
            n += 1
    assert n > 1000


# ------------------------------------------------------------------ the platoon step
def _spy(monkeypatch, module):
    seen = []
    real = module.daqp_solve

    def spy(*a):
        seen.append(tuple(_bits(np.asarray(v)) for v in a))
        return real(*a)
    monkeypatch.setattr(module, "daqp_solve", spy)
    return seen


@pytest.mark.parametrize("which", ["team", "perturbed"])
def test_platoon_step_same_bits_as_before(which, request, monkeypatch):
    from setsynth.runtime import smallqp
    from setsynth.runtime.separation import motion_bounds
    team = request.getfixturevalue(which)
    seen = _spy(monkeypatch, smallqp)
    rng = np.random.default_rng(7)
    m = team.model
    d, nu = m.dim, m.B.shape[1]
    solved = none = 0
    for s in range(300):
        ps = team.platoon[s % len(team.platoon)]
        cor = ps.c
        j = int(rng.integers(0, len(cor.sets)))
        x = np.r_[cor.centers[max(j - 1, 0)][:d] + rng.normal(size=d) * 0.3, rng.normal(size=m.A.shape[0] - d) * 0.05]
        Gm, gm = motion_bounds(x[:d], team.delta)
        k = int(rng.integers(0, 4))
        if s % 7 == 0:
            rows = (np.zeros((0, d)), np.zeros(0))               # no rows
        else:
            Gs = rng.normal(size=(k, d))
            rows = (np.concatenate([Gs, Gm]), np.r_[Gs @ x[:d] + rng.uniform(-0.2, 1.0, size=k), gm])
        seen.clear()
        want = _ref_platoon_move(ps, x, j, rows, DenseQP(nu + d))
        got = ps.move(x, j, rows, DenseQP(nu + d))
        assert len(seen) == 2 and seen[0] == seen[1]            # DAQP given the same bits
        assert _bits(got) == _bits(want)
        solved += want is not None
        none += want is None
    assert solved > 30 and none > 0
    for t in team.platoon[0]._tpl.values():                      # the templates: read-only, G0 then zeros
        assert not t.flags.writeable


# ------------------------------------------------------------------ the DMPC and its check
@pytest.mark.parametrize("N", [1, 2, 3])
def test_dmpc_same_bits_as_before(ctl, N, monkeypatch):
    from setsynth.runtime import dmpc
    st = ctl.dmpc(N)
    seen = _spy(monkeypatch, dmpc)
    solved = 0
    for x, r, _, options, rows, slots in _problems(ctl, 40 + N, n=150):
        seen.clear()
        want = _ref_dmpc_solve(st, x, r, slots, options, rows)
        n_ref = len(seen)
        got = st.solve(x, r, slots, options, rows)
        assert seen[:n_ref] == seen[n_ref:]
        assert _bits(got) == _bits(want)
        solved += want is not None
    assert solved > 30


def test_dmpc_check_same_answer_as_before(ctl):
    """The exact check on answers near and on every bound: |u| = u_box exactly and one ulp beyond,
    NaN and infinite entries, negative zeros, p̄ on (13)'s boundary and across it."""
    rng = np.random.default_rng(11)
    for N in (1, 2, 3):
        st = ctl.dmpc(N)
        nm, d = st._nm, ctl.model.dim
        ub = st._ubox
        results = set()
        for x, r, _, options, rows, _slots in _problems(ctl, 60 + N, n=60):
            Gf, gf = options[0]
            Ge, ge = np.concatenate([Gf, rows[0]]), np.concatenate([gf, rows[1]])
            hsp = st._HS.dot(r)
            h13 = st._h0 - hsp
            Phx = st._PhiS.dot(x)
            for t in range(12):
                u = rng.uniform(-1, 1, size=nm) * ub
                kind = t % 6
                if kind == 1:
                    u[rng.integers(nm)] = ub[0] * rng.choice([-1.0, 1.0])
                elif kind == 2:
                    i = rng.integers(nm)
                    u[i] = np.nextafter(ub[i], np.inf) * rng.choice([-1.0, 1.0])
                elif kind == 3:
                    u[rng.integers(nm)] = rng.choice([np.nan, np.inf, -np.inf, -0.0])
                pbar = r + rng.normal(size=d) * rng.choice([1e-3, 0.1, 1.0])
                if kind == 4:                                  # (13) tight on one row: −HS p̄ = h13 there
                    pbar = r.copy()
                if kind == 5:
                    pbar = np.where(rng.random(d) < 0.5, -0.0, pbar)
                z = np.r_[u, pbar]
                for h, p in ((h13, Phx), (None, None)):
                    want = _ref_dmpc_check(st, x, z, Ge, ge, r, h, p)
                    got = st._check(x, z, Ge, ge, r, h, p)
                    assert _bits(got) == _bits(want)
                    results.add(want is None)
        assert results == {True, False}


def test_dmpc_negated_rows_give_the_negated_product(ctl):
    """The check's premise: ``(−HS).dot(p)`` equals ``−(HS.dot(p))`` entry by entry (negation is
    exact and the same BLAS kernel sums both in the same order) — on the stored arrays and on
    copies at other memory offsets (a kernel choosing its blocking by alignment would show here)."""
    rng = np.random.default_rng(12)
    for N in (1, 2, 3):
        st = ctl.dmpc(N)
        HS, mHS = st._HS, st._mHS
        d = HS.shape[1]
        for off in range(4):                                   # 8-byte shifts of a copy
            buf = np.empty(HS.size + off)
            H2 = buf[off:].reshape(HS.shape)
            H2[...] = HS
            M2 = -H2
            for _ in range(250):
                p = rng.normal(size=d) * rng.choice([1e-8, 1.0, 1e8])
                want = -(HS.dot(p))
                assert np.array_equal(mHS.dot(p), want) and np.array_equal(M2.dot(p), want)
                assert np.array_equal(H2.dot(p), HS.dot(p))


# ------------------------------------------------------------------ index_of
@pytest.mark.filterwarnings("ignore:invalid value encountered", "ignore:overflow encountered")
def test_index_of_same_answer_as_before(team):
    from copy import copy
    rng = np.random.default_rng(13)
    special = [0.0, -0.0, np.nan, np.inf, -np.inf, 5e-324, 1e-300, 1e300, 8.98846567431158e307, 1.7976931348623157e308]
    for cor in team.corridors:
        C = np.asarray(cor.centers)
        n = C.shape[1]
        found = 0
        for t in range(800):
            x = C[rng.integers(0, len(C))] + rng.normal(size=n) * rng.choice([1e-3, 0.3, 3.0, 30.0])
            if t % 10 == 0:
                x[rng.integers(n)] = rng.choice(special)
            if t % 50 == 1:
                x = np.full(n, rng.choice(special))
            if t % 10 == 2:                                  # on a set's boundary: H x = h exactly where it can be
                j = rng.integers(len(cor.sets))
                H, h = cor.sets[j]
                x = np.linalg.lstsq(H[:n], h[:n], rcond=None)[0] if len(h) >= n else x
            want = _ref_index_of(cor, x)
            assert cor.index_of(x) == want
            found += want >= 0
            xm = float(np.max(np.abs(x)))
            if 0 < xm < 2.0 ** 1023:                         # the bound used: at least the bound for ‖x‖_∞
                Hall, lim, scale, _, bounds = cor._htol[3]
                assert (bounds[math.frexp(xm)[1]] >= lim + scale * xm).all()
        assert found > 100
        # points whose row i of set j is within ~1e-13 of its bound h_i + tol, on both sides (the
        # screen's margin is SCREEN = 1e-12 of the row's scale: a screen without it skips a set
        # that passes here)
        boundary = 0
        for j, (H, h) in enumerate(cor.sets):
            c = C[max(j - 1, 0)]
            for i in rng.choice(len(h), size=min(4, len(h)), replace=False):
                for eps in (0.0, 1e-15, 1e-13, -1e-13):
                    a = H[i]
                    x = c + a * ((h[i] + 1e-9 - a @ c - eps * (abs(h[i]) + 1)) / (a @ a))
                    want = _ref_index_of(cor, x)
                    assert cor.index_of(x) == want
                    boundary += want == j
        assert boundary > 10
        # a family with a set of no rows: no screen (every set tested exactly, in order)
        c2 = copy(cor)
        c2.sets = [(np.zeros((0, n)), np.zeros(0))] + list(cor.sets[1:])
        c2.__dict__.pop("_htol", None)
        c2.__dict__.pop("_htol_ref", None)
        for x in C[:5]:
            assert c2.index_of(x) == _ref_index_of(c2, x) == 0
