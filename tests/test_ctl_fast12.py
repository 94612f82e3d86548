"""Issue 9, round 12: the controllers' calls made cheaper without changing a bit.

Each new path is checked here against the code it replaces, kept below as ``_ref_*`` (the code of
main ebf4124, verbatim but for its docstrings), bit for bit, on random inputs that reach the edge
cases. The run hashes themselves are checked by tests/test_batch.py and benchmarks/scale.py.
"""
import os

import numpy as np
import pytest

from setsynth.runtime import dmpc as _dmpc
from setsynth.runtime import kernels, smallqp
from setsynth.runtime.qp import FEAS_TOL, SMALL, _walk2, le_all, qp2
from setsynth.runtime.smallqp import TIGHTEN, solve_qp


# ------------------------------------------------------------------ the code replaced (main ebf4124)
def _ref_enabled():
    if os.environ.get("SETSYNTH_JIT", "1") == "0":
        return False
    if kernels._NUMBA is None:
        try:
            import numba
            kernels._NUMBA = numba
        except ImportError:
            kernels._NUMBA = False
    return kernels._NUMBA is not False


def _ref_work(self, k):
    w = self.__dict__.setdefault("_ref_works", {}).get(k)
    if w is None:
        A = np.zeros((self.n_fixed + k, self.nz))
        A[: self.n_fixed] = self.fixed
        w = self._ref_works[k] = (A, np.empty(self.n_fixed + k))
    return w


def _ref_dmpc_solve(self, x, pbar_prev, slots, free_options, sep):
    nm, nf = self._nm, self.n_fixed
    slots = np.asarray(slots, float)
    lin = self._Lx.dot(x) - self._Ls.dot(slots[: self.N].ravel())
    lin[nm:] -= self._2w * slots[-1]
    hsp = self._HS.dot(pbar_prev)
    uf = np.concatenate([self._ub, self._hfix - self._H0Phi.dot(x), self._h13 - hsp])
    Phx = self._PhiS.dot(x)
    h13 = self._h0 - hsp
    lf = self._lf
    Gs, gs = sep
    best = None
    for Gf, gf in free_options:
        Ge = np.concatenate([Gf, Gs])
        ge = np.concatenate([gf, gs])

        def daqp_once(Ge=Ge, ge=ge):
            k = len(ge)
            A, bu = _ref_work(self, k)
            A[nf:, nm:] = Ge
            bu[:nf] = uf
            np.subtract(ge, 1e-7, out=bu[nf:])
            return _dmpc.daqp_solve(self.Pq, lin, A, bu, self._lower(k))

        def check(z, Ge=Ge, ge=ge):
            X = self._check(x, z, Ge, ge, pbar_prev, h13, Phx)
            return None if X is None else (z, X)

        out = smallqp.solve_paths(daqp_once, lambda Ge=Ge, ge=ge: self._osqp(lin, lf, uf, Ge, ge), check)
        if out is None:
            continue
        z, X = out
        if len(free_options) > 1:
            cost = (0.5 * z).dot(self.Pq).dot(z) + lin.dot(z)
            if best is not None and not cost < best[0]:
                continue
        else:
            cost = None
        best = (cost, z[: self._nu].copy(), z[nm:].copy(), X)
    return None if best is None else best[1:]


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
            if len(gz) <= SMALL:                    # qp2's own path, without its wrapper (G, g: float64)
                z = _walk2(self._qc, self._Q2, q2[0], q2[1], GG, gz, FEAS_TOL)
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


def _dmpc_inputs(team, seed, n):
    """test_ctl_fast's random DMPC inputs, varied: one or two pieces (the same row count, or not),
    the tube's cached read-only pieces, no separation rows, far states and slots (infeasible
    problems), the slots given as a list."""
    rng = np.random.default_rng(seed)
    tb = team.tube
    for s, (x, r, _, options, rows, slots) in enumerate(_problems(team, seed, n)):
        kind = s % 5
        if kind == 1:
            options = [tb.arena_piece()] + [tb.region_piece(c.region) for c in team.corridors[:1]]
        elif kind == 2:
            d = len(r)
            rows = (np.array(rows[0][-2 * d:]), np.array(rows[1][-2 * d:]))
            if rng.random() < 0.5:
                rows = (np.zeros((0, d)), np.zeros(0))
        elif kind == 3:
            x = x + rng.normal(size=x.shape) * rng.choice([0.3, 3.0])
            slots = slots + rng.normal(size=slots.shape) * 5.0
        elif kind == 4:
            options = options + [(np.array(options[0][0]), np.array(options[0][1]) - 0.01)]   # same k
            slots = slots.tolist()
        yield x, r, slots, options, rows


def _spy(monkeypatch):
    """Every DAQP call of the DMPC: the bits of its inputs (all of bu and A: a value left over in a
    kept array would show)."""
    seen = []
    real = _dmpc.daqp_solve

    def spy(*a):
        seen.append(tuple(_bits(np.array(v)) for v in a))
        return real(*a)
    monkeypatch.setattr(_dmpc, "daqp_solve", spy)
    return seen


# ------------------------------------------------------------------ the DMPC's arrays kept per solver
@pytest.mark.parametrize("N", [1, 2, 3])
def test_dmpc_same_bits_as_before(ctl, N, monkeypatch):
    """The DMPC with its bounds written in place against ebf4124's solve: the same DAQP inputs (every
    entry of A, bu and the bounds), the same answer, the same paths counted; one solver object
    through all the problems (its kept arrays re-used across row counts)."""
    st = ctl.dmpc(N)
    seen = _spy(monkeypatch)
    got_paths = {}
    for x, r, slots, options, rows in _dmpc_inputs(ctl, 70 + N, 120):
        seen.clear()
        c0 = smallqp.qp_counts()
        want = _ref_dmpc_solve(st, x, r, slots, options, rows)
        c1 = smallqp.qp_counts()
        n_ref = len(seen)
        got = st.solve(x, r, slots, options, rows)
        c2 = smallqp.qp_counts()
        assert seen[:n_ref] == seen[n_ref:]
        assert _bits(got) == _bits(want)
        for k in set(c0) | set(c1) | set(c2):
            d1, d2 = c1.get(k, 0) - c0.get(k, 0), c2.get(k, 0) - c1.get(k, 0)
            assert d1 == d2
            got_paths[k] = got_paths.get(k, 0) + d1
    assert got_paths.get("daqp", 0) > 20 and got_paths.get("daqp_infeasible", 0) > 0


@pytest.mark.parametrize("how", ["failed", "garbage", "osqp"])
def test_dmpc_fallback_and_osqp_paths_same_bits(team, how, monkeypatch):
    """The OSQP paths see the same fixed bounds as before (a copy of the kept array): DAQP failing,
    DAQP answering a point that fails the check, and OSQP as the primary solver."""
    from setsynth.runtime.smallqp import use_solver
    st_new, st_ref = team.dmpc(2), team.dmpc(2)         # own OSQP workspaces (they keep state)
    real = _dmpc.daqp_solve
    if how == "failed":
        monkeypatch.setattr(_dmpc, "daqp_solve", lambda *a: (None, "failed"))
    elif how == "garbage":
        def off(*a):                                     # an "optimum" that fails the exact check
            z, status = real(*a)
            return (None, status) if z is None else (z + 5.0, "optimal")
        monkeypatch.setattr(_dmpc, "daqp_solve", off)
    seen = 0
    with use_solver("osqp" if how == "osqp" else "daqp"):
        for x, r, slots, options, rows in _dmpc_inputs(team, 90, 40):
            want = _ref_dmpc_solve(st_ref, x, r, slots, options, rows)
            got = st_new.solve(x, r, slots, options, rows)
            assert _bits(got) == _bits(want)
            seen += want is not None
    assert seen > 5


def test_dmpc_kept_bounds_stay(team):
    """The input bounds written once into a solver's kept bu (u_box − 1e-9) are still there after
    solves (DAQP does not write its inputs)."""
    st = team.dmpc(3)
    for x, r, slots, options, rows in _dmpc_inputs(team, 91, 30):
        st.solve(x, r, slots, options, rows)
    for w in st._works.values():
        assert w[1][: st._nm].tobytes() == st._ub.tobytes()
        assert w[0][: st.n_fixed].tobytes() == st.fixed.tobytes()


# ------------------------------------------------------------------ the governor's kept row templates
def _ro(a):
    """A read-only copy owning its data (as the tube's cached pieces are)."""
    a = np.array(a, float)
    a.setflags(write=False)
    return a


def _gov_inputs(team, seed, n):
    """Governor inputs with pieces of every kind: writable, read-only owning their data (new ones
    and the tube's cached ones, met again with other numbers of rows before them), read-only views
    (not kept), one and several pieces; no separation rows, or the motion rows alone."""
    rng = np.random.default_rng(seed)
    tb = team.tube
    kept = [_ro(tb.arena_piece()[0]), _ro(tb.arena_piece()[1])]
    for s, (x, r, target, options, rows, _) in enumerate(_problems(team, seed, n)):
        kind = s % 6
        if kind == 1:
            options = [(_ro(G), _ro(g)) for G, g in options]
        elif kind == 2:
            options = [tb.arena_piece()] + [tb.region_piece(c.region) for c in team.corridors[:2]]
        elif kind == 3:
            d = len(r)
            rows = (np.array(rows[0][-2 * d:]), np.array(rows[1][-2 * d:]))
            if rng.random() < 0.3:
                rows = (np.zeros((0, d)), np.zeros(0))
        elif kind == 4:
            big = np.vstack([tb.arena_piece()[0]] * 2)
            big.setflags(write=False)
            options = [(big[: len(big) // 2], tb.arena_piece()[1])]    # a read-only view
        elif kind == 5:
            options = [tuple(kept)] + options
        yield x, r, target, options, rows


def test_governor_same_bits_as_before(ctl):
    """The governor with its kept templates against ebf4124's move: the same answer and the same
    walk paths counted, over pieces of every kind; the templates read-only, keyed by the piece
    object itself (kept with them) and bounded in number."""
    from collections import Counter

    from setsynth.runtime import qp
    seen: Counter = Counter()
    gov = ctl.governor
    for seed in (3,):
        for x, r, target, options, rows in _gov_inputs(ctl, seed, 300):
            c0 = qp.COUNTS.copy()
            want = _ref_governor_move(gov, x, r, target, options, rows)
            c1 = qp.COUNTS.copy()
            got = gov.move(x, r, target, options, rows)
            assert _bits(got) == _bits(want)
            assert qp.COUNTS - c1 == c1 - c0
            seen[(want is None, len(options) > 1)] += 1
    assert seen[(False, False)] > 50 and seen[(False, True)] > 50 and seen[(True, False)] + seen[(True, True)] > 0
    assert gov._tpl and len(gov._tpl) <= 257
    for (i, nb), (G, t) in gov._tpl.items():
        assert id(G) == i and not t.flags.writeable and not G.flags.writeable and G.base is None
        assert t[nb:].tobytes() == G.tobytes() and not t[len(gov._mHS):nb].any()


def test_governor_templates_bounded(team):
    """More than 256 kept pieces: the templates are dropped and built again, with the same answers."""
    gov = team.governor
    rng = np.random.default_rng(5)
    probs = list(_problems(team, 6, 300))
    for x, r, target, options, rows, _ in probs:
        G, g = options[0]
        piece = (_ro(G + rng.normal(size=G.shape) * 1e-3), _ro(g))
        want = _ref_governor_move(gov, x, r, target, [piece], rows)
        assert _bits(gov.move(x, r, target, [piece], rows)) == _bits(want)
        assert len(gov._tpl) <= 257
    # one writable piece (and a view of one) changed in place between calls: never a template
    d = team.model.dim
    G = np.zeros((3, d))
    ro = np.zeros((3, d))
    for x, r, target, _o, rows, _ in probs[:80]:
        G[...] = rng.normal(size=G.shape)                     # rows through the neighbourhood
        g = G @ r + rng.uniform(-0.2, 1.0, size=len(G))
        ro.setflags(write=True)
        ro[...] = G
        ro.setflags(write=False)                              # owning its data, read-only now
        for piece in ((G, g), (ro[:], g)):
            want = _ref_governor_move(gov, x, r, target, [piece], rows)
            assert _bits(gov.move(x, r, target, [piece], rows)) == _bits(want)


# ------------------------------------------------------------------ kernels.enabled, kept
def test_enabled_follows_every_change_of_the_environment(monkeypatch):
    """The kept answer against the environment read afresh, after every kind of change: set, set to
    the same value again, another value, deleted, the whole environment cleared or replaced by
    another mapping, and ``_NUMBA`` changed (a missing numba)."""
    steps = [("set", "0"), ("set", "0"), ("set", "1"), ("del", None), ("set", "yes"), ("set", "0"),
             ("clear", None), ("set", ""), ("numba", False), ("set", "1"), ("numba", None), ("del", None),
             ("set", "0"), ("dict", {"SETSYNTH_JIT": "0"}), ("dict", {}), ("back", None), ("set", "1")]
    real = os.environ
    monkeypatch.setattr(kernels, "_NUMBA", kernels._NUMBA)
    monkeypatch.setattr(kernels, "_LAST", (None, None, None, False))
    saved = dict(real)
    try:
        for what, v in steps:
            if what == "set":
                monkeypatch.setenv("SETSYNTH_JIT", v)
            elif what == "del":
                monkeypatch.delenv("SETSYNTH_JIT", raising=False)
            elif what == "clear":
                os.environ.clear()
            elif what == "numba":
                kernels._NUMBA = v
            elif what == "dict":
                monkeypatch.setattr(os, "environ", dict(v))
            elif what == "back":
                monkeypatch.setattr(os, "environ", real)
            for _ in range(3):                               # the first call reads, the others keep
                numba_state = kernels._NUMBA
                got = kernels.enabled()
                kernels._NUMBA = numba_state                 # the reference reads the same state
                assert got == _ref_enabled(), (what, v)
    finally:
        real.clear()
        real.update(saved)


def test_enabled_is_kept_between_changes(monkeypatch):
    """Between two changes the answer comes from ``_LAST`` (not read again): a stale entry planted
    with the current objects is returned, and any change of the variable drops it."""
    monkeypatch.setenv("SETSYNTH_JIT", "1")
    truth = kernels.enabled()
    last = kernels._LAST
    assert last[0] is os.environ and last[3] == truth
    monkeypatch.setattr(kernels, "_LAST", last[:3] + (not truth,))
    assert kernels.enabled() is (not truth)                  # kept
    monkeypatch.setenv("SETSYNTH_JIT", "0")                  # another value: read afresh
    assert kernels.enabled() is False
    monkeypatch.setenv("SETSYNTH_JIT", "1")
    assert kernels.enabled() == truth
    monkeypatch.setattr(kernels, "_LAST", kernels._LAST[:3] + (not truth,))
    monkeypatch.delenv("SETSYNTH_JIT")                       # deleted: read afresh
    assert kernels.enabled() == truth
