"""The small passes (issue 9): the Python-float paths of tables of a few cells give the numpy code's bits.

Every small path — ``separation.certify_rows``/``bounds`` (:func:`~setsynth.runtime.separation.certify_list`),
``batch.rows_pass``/``evidence_pass``/``relay_pass`` and ``Step.after`` (``_rows_small``, ``_evidence_small``,
``_relay_small``), ``knowledge.relay_select``/``pack_relays`` and ``safety.Evidence.step``
(``_step_small``) — is compared with the numpy code kept as the reference (its size constant set to
0), bit for bit (bytes and dtype), on random small tables with cells placed exactly on every radius
(the rows' ``reach + δ`` with ``δ a``, the evidence's ``lim + δ a``, the relay's radius) and a few
ulps off it, pads, centres on the reference, extreme (NaN-free) magnitudes, 2-D and 3-D. The compiled
passes are kept off (their own tests: test_pass_kernels.py).
"""
from __future__ import annotations

import numpy as np
import pytest

from setsynth.runtime import batch, kernels_pass, knowledge, safety, separation
from setsynth.runtime.batch import evidence_limit, evidence_pass, relay_pass, rows_pass
from setsynth.runtime.knowledge import PAD, Work, pack_relays, relay_select
from setsynth.runtime.separation import Shape, bounds, certify_rows

DELTA, REACH, AMIN, RADIUS, COMM = 0.25, 1.0, 0.5, 0.375, 3.0


def _same(x, y, what=""):
    x, y = np.asarray(x), np.asarray(y)
    assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), what


@pytest.fixture
def numpy_ref(monkeypatch):
    """``ref(fn, *a)``: fn on the numpy paths (every small size constant 0); the compiled passes off."""
    monkeypatch.setattr(kernels_pass, "use", lambda cells: False)

    def ref(fn, *a, **k):
        with pytest.MonkeyPatch.context() as m:
            m.setattr(batch, "SMALL_CELLS", 0)
            m.setattr(separation, "SMALL", 0)
            m.setattr(knowledge, "SMALL", 0)
            m.setattr(safety, "SMALL_TEAM", 0)
            return fn(*a, **k)
    return ref


def _shape(rng, d, kind):
    if kind == "box":
        V = np.array(np.meshgrid(*[[-0.5, 0.5]] * d)).reshape(d, -1).T
    else:                                           # a generic polytope (points inside too)
        V = rng.normal(size=(12, d)) * 0.4
    return Shape(V)


def _on(rng, R, dist, d):
    """Cells at exactly ``dist`` (k,) from R (d,) where the arithmetic allows (along an axis from a
    dyadic R: ``‖(x, 0)‖ = x`` exactly), a few ulps off it, or in a generic direction."""
    k = len(dist)
    C = np.empty((k, d))
    for i in range(k):
        mode = rng.choice([0, 0, 0, 1, 2])
        if mode == 0:                               # exact: along ±axis
            e = np.zeros(d)
            e[rng.integers(0, d)] = rng.choice([-1.0, 1.0])
            C[i] = R + e * dist[i]
        elif mode == 1:                             # a few ulps off, along an axis
            e = np.zeros(d)
            e[rng.integers(0, d)] = rng.choice([-1.0, 1.0])
            C[i] = R + e * (dist[i] + rng.integers(-3, 4) * np.spacing(dist[i]))
        else:                                       # generic direction
            u = rng.normal(size=d)
            C[i] = R + u / np.linalg.norm(u) * dist[i]
    return C


def _tables(rng, n, K, d, t, scale=1.0, sh=None):
    """n agents' tables of K columns (the last few pads), references R (dyadic: exact ties) and new
    references Rn; cells on the rows' radius (about R), the evidence's and the relay's (about Rn)."""
    R = np.round(rng.uniform(-4, 4, (n, d)) * 8) / 8 * scale
    Rn = R + np.round(rng.uniform(-DELTA, DELTA, (n, d)) / np.sqrt(d) * 64) / 64 * scale
    ts = rng.integers(-1, t + 1, (n, K))
    fz = np.where(rng.random((n, K)) < 0.3, rng.integers(-1, t + 3, (n, K)), -1)
    age = np.maximum(t - np.maximum(ts, fz), 0)
    lim = evidence_limit(sh, RADIUS * scale, COMM * scale)
    C = np.empty((n, K, d))
    for a in range(n):
        kind = rng.integers(0, 5, K)
        for kk, base, dist in ((0, R[a], (REACH + DELTA) * scale + DELTA * scale * age[a]),
                               (1, Rn[a], lim + DELTA * scale * age[a]),
                               (2, Rn[a], np.full(K, 2.0 * scale))):
            m = kind == kk
            C[a, m] = _on(rng, base, dist[m], d)
        m = kind == 3
        C[a, m] = R[a] + rng.uniform(-3, 3, (int(m.sum()), d)) * scale
        C[a, kind == 4] = Rn[a]                     # on the new reference (‖D‖ = 0: the 1e-12 floor)
    sa = rng.normal(size=(n, K, d))
    sa /= np.linalg.norm(sa, axis=2, keepdims=True)
    sb = rng.normal(size=(n, K)) * scale
    su = np.where(rng.random((n, K)) < 0.5, rng.integers(t - 2, t + 3, (n, K)), -1)
    # a side promise along the row's own direction now and then (isclose(n, −s) true)
    sa[:, ::3] = np.round(sa[:, ::3])
    uid = np.argsort(rng.random((n, K)), axis=1) + 1 + 100 * np.arange(n)[:, None]
    npad = int(rng.integers(0, 3))                  # pads: the last columns (Store's layout)
    if npad:
        C[:, -npad:], uid[:, -npad:], ts[:, -npad:], fz[:, -npad:] = PAD, -1, -1, -1
        su[:, -npad:], sa[:, -npad:], sb[:, -npad:] = -1, 0.0, 0.0
    return (uid, C, ts, fz.astype(np.int32), sa, sb, su.astype(np.int32)), R, Rn


CASES = [(d, n, K, scale, kind) for d in (2, 3) for n, K in ((1, 5), (5, 5), (3, 9), (4, 16))
         for scale in (1.0, 1e-150, 1e150) for kind in ("box", "poly")]


@pytest.mark.parametrize("d,n,K,scale,kind", CASES)
def test_rows_evidence_relay_small_equal_numpy(d, n, K, scale, kind, numpy_ref, monkeypatch):
    rng = np.random.default_rng([d, n, K, int(np.log10(scale)) + 200, len(kind)])
    sh = _shape(rng, d, kind)
    for mod, name in ((batch, "SMALL_CELLS"), (knowledge, "SMALL")):     # (the small paths past their size rule too)
        monkeypatch.setattr(mod, name, max(getattr(mod, name), n * K))
    ties = {"rows": 0, "far": 0, "relay": 0}
    for _it in range(10):
        t = int(rng.integers(2, 12))
        tab, R, Rn = _tables(rng, n, K, d, t, scale, sh)
        args = (sh, DELTA * scale, REACH * scale, AMIN * scale)
        for work in (None, Work(tab[2].shape)):
            wref = None if work is None else Work(tab[2].shape)        # (the numpy evidence reads its rows' ages)
            got = rows_pass(t, R, *tab, *args, work)
            want = numpy_ref(rows_pass, t, R, *tab, *args, wref)
            assert got.small and not want.small
            for f in ("A", "c", "ids", "ages", "G", "g", "N", "Q", "keep", "off"):
                _same(getattr(got, f), getattr(want, f), f)
            for k in range(n):
                for x, y in zip(got.of(k), want.of(k)):
                    _same(x, y)
            ev = (sh, DELTA * scale, RADIUS * scale, COMM * scale)
            e_got = evidence_pass(t, Rn, *tab, got, *ev, work)
            e_want = numpy_ref(evidence_pass, t, Rn, *tab, want, *ev, wref)
            for x, y in zip(e_got, e_want):
                _same(x, y, "evidence")
            # the numpy evidence on the small rows (its work arrays without the rows pass's ages)
            for x, y in zip(numpy_ref(evidence_pass, t, Rn, *tab, got, *ev, Work(tab[2].shape)), e_want):
                _same(x, y, "evidence on small rows")
            # side promises along the rows' directions, within and beyond isclose's tolerances
            sa, su = tab[4].copy(), tab[6].copy()
            eps = rng.choice([0.0, 5e-9, 3e-6, 3e-5], len(got.A))
            sa[got.A, got.c] = -(got.N * (1 + eps[:, None]))
            su[got.A, got.c] = t
            te = tab[:4] + (sa, tab[5], su)
            e_got = evidence_pass(t, Rn, *te, got, *ev)
            for x, y in zip(e_got, numpy_ref(evidence_pass, t, Rn, *te, want, *ev)):
                _same(x, y, "evidence, sides")
            own = rng.integers(0, 50, n)
            for rmax in (1, 2, 16):
                for o in (own, None):
                    a = relay_pass(t, Rn, *tab, 2.0 * scale, 3, own=o, rmax=rmax)
                    b = numpy_ref(relay_pass, t, Rn, *tab, 2.0 * scale, 3, own=o, rmax=rmax)
                    for x, y in zip(a, b):
                        _same(x, y, "relay")
                    sel = relay_select(t, Rn, tab[1], tab[2], 2.0 * scale, 3, uid=tab[0], counts=True, own=o,
                                       rmax=rmax)
                    ref = numpy_ref(relay_select, t, Rn, tab[1], tab[2], 2.0 * scale, 3, uid=tab[0], counts=True,
                                    own=o, rmax=rmax)
                    for x, y in zip(sel, ref):
                        _same(x, y, "relay_select")
                    _same(pack_relays(*tab, *sel[:2]), numpy_ref(pack_relays, *tab, *ref[:2]), "pack_relays")
        # the guard's power: cells exactly on each radius (the numpy formulas' own arithmetic)
        age = np.maximum(t - np.maximum(tab[2], tab[3]), 0)
        D0 = np.sqrt(((tab[1] - R[:, None]) ** 2).sum(-1))
        D1 = np.sqrt(((tab[1] - Rn[:, None]) ** 2).sum(-1))
        ties["rows"] += int(np.sum(D0 - DELTA * scale * age == REACH * scale + DELTA * scale))
        ties["far"] += int(np.sum(D1 == evidence_limit(sh, RADIUS * scale, COMM * scale) + DELTA * scale * age))
        ties["relay"] += int(np.sum(D1 == 2.0 * scale))
    if n * K >= 25:
        assert min(ties.values()) > 0, ties


@pytest.mark.parametrize("d", [2, 3])
def test_certify_rows_and_bounds_small_equal_numpy(d, numpy_ref):
    """Ties of the candidate directions with the Euclidean one (centres along an axis or a diagonal),
    a centre on the reference and 1e-13 from it, side promises both used and not, extreme scales."""
    rng = np.random.default_rng(40 + d)
    W = separation.candidate_directions(d)
    for it in range(200):
        sh = _shape(rng, d, "box" if it % 2 else "poly")
        scale = [1.0, 1e-150, 1e150, 1e-3][it % 4]
        k = int(rng.integers(1, separation.SMALL + 1))          # (at most SMALL rows: the small path)
        r0 = np.round(rng.uniform(-3, 3, d) * 4) / 4 * scale
        C = r0 + rng.uniform(-4, 4, (k, d)) * scale
        m = rng.random(k) < 0.3
        C[m] = r0 - W[rng.integers(0, len(W), int(m.sum()))] * 2.0 * scale      # on a candidate direction
        m = rng.random(k) < 0.4                     # ulps off one: the Euclidean gap within ulps of its
        C[m] = r0 - (W[rng.integers(0, len(W), int(m.sum()))] * rng.uniform(0.5, 3) + rng.normal(size=(int(m.sum()), d))
                     * 1e-15) * scale               # (the choice's tie: every rounding step counts)
        C[0] = r0
        if k > 1:
            C[1] = r0 + 1e-13
        ages = rng.integers(0, 6, k)
        S = rng.normal(size=(k, d))
        S /= np.linalg.norm(S, axis=1, keepdims=True)
        sides = (S, rng.normal(size=k) * scale, rng.random(k) < 0.5)
        r0s = r0 + np.zeros((k, d))
        for r in (r0, r0s):
            for sd in (None, sides):
                got = certify_rows(sh, r, C, ages, AMIN * scale, DELTA * scale, sd)
                want = numpy_ref(certify_rows, sh, r, C, ages, AMIN * scale, DELTA * scale, sd)
                for x, y in zip(got, want):
                    _same(x, y, "certify_rows")
                rn = r + rng.uniform(-1, 1, np.shape(r)) * scale
                _same(bounds(sh, rn, got[2], got[3]), numpy_ref(bounds, sh, rn, want[2], want[3]), "bounds")


def _evidence_feed(rng, L, steps, flat, ev):
    """Random certificates (a pair several times, NaN, −inf, exact ties, ±0) and pairs in range."""
    ids = ev.ids
    for t in range(steps):
        moved = rng.random(L) < 0.7
        E = int(rng.integers(0, 4 * L))
        A = np.sort(rng.integers(0, L, E))
        other = (A + rng.integers(1, L, E)) % L
        bound = np.round(rng.uniform(-1, 2, E), 1)
        bound[rng.random(E) < 0.15] = np.nan
        bound[rng.random(E) < 0.05] = -np.inf
        bound[rng.random(E) < 0.05] = -0.0
        ages = rng.integers(0, 4, E)
        allp = np.array([(a, b) for a in range(L) for b in range(a + 1, L)], np.int64).reshape(-1, 2)
        pairs = allp[rng.random(len(allp)) < 0.5]
        pairs = pairs[rng.permutation(len(pairs))][:, ::(1 if t % 2 else -1)]
        recs = [{"action": "dmpc" if m else "hold"} for m in moved]
        P = rng.uniform(0, 2 * L ** 0.5, (L, 2))
        if flat:
            ev.step(t, None, recs, (A, ids[other], bound, ages), pairs=pairs)
        else:
            for k in range(L):
                s = A == k
                recs[k].update(ids=ids[other[s]], bound=bound[s], ages=ages[s])
            ev.step(t, P, recs, pairs=pairs if t % 3 else None)
    return ev.table(), (ev.key, ev.bound, ev.by, ev.age)


@pytest.mark.parametrize("L,flat", [(2, True), (5, True), (5, False), (16, True), (16, False)])
def test_evidence_step_small_equals_numpy(L, flat, numpy_ref, monkeypatch):
    monkeypatch.setattr(safety, "SMALL_TEAM", max(safety.SMALL_TEAM, L))
    sh = Shape(np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]]))
    calls = []
    small = safety.Evidence._step_small
    monkeypatch.setattr(safety.Evidence, "_step_small", lambda *a: calls.append(1) or small(*a))
    for seed in range(3):
        rng = np.random.default_rng([L, seed])
        ids = sorted(rng.choice(np.arange(1, 5 * L), L, replace=False).tolist())
        starts = {u: rng.uniform(0, 2 * L ** 0.5, 2) for u in ids}
        st = rng.bit_generator.state
        got = _evidence_feed(rng, L, 15, flat, safety.Evidence(ids, starts, sh, 2.0))
        assert len(calls) == 15
        calls.clear()
        rng.bit_generator.state = st
        want = numpy_ref(_evidence_feed, rng, L, 15, flat, safety.Evidence(ids, starts, sh, 2.0))
        assert not calls
        _same(got[0], want[0], "rows")
        for x, y in zip(got[1], want[1]):
            _same(x, y, "memory")
        tab = got[0]
        assert L < 5 or np.isnan(tab["bound"]).any() and (tab["by"] == -1).any() and (tab["by"] == 0).any()


def test_reference_mission_small_paths_equal_numpy(reference, numpy_ref, monkeypatch):
    """The whole reference mission on the small paths (``Step`` included) and on numpy: the same run,
    and every step's relay blocks and evidence (``Step.after``) the same bits."""
    from test_scale import _same as same_run

    from setsynth.runtime import simulate
    seen: list = []
    pack = batch.pack_blocks

    def keep(out, M, off):
        seen.append((M.copy(), off.copy()))
        return pack(out, M, off)
    monkeypatch.setattr(batch, "pack_blocks", keep)
    after = batch.Step.after

    def after_kept(self, *a, **k):
        after(self, *a, **k)
        seen.append(tuple(np.array(x) for x in self.evidence))
    monkeypatch.setattr(batch.Step, "after", after_kept)
    a = simulate(reference.scenario, reference, steps=200, batched=True)
    got, seen[:] = list(seen), []
    b = numpy_ref(simulate, reference.scenario, reference, steps=200, batched=True)
    same_run(a, b)
    assert len(a.safety) and len(got) == len(seen) == 400
    for x, y in zip(got, seen):
        for u, v in zip(x, y):
            _same(u, v, "Step.after")
    assert sum(len(x[0]) for x in got[::2]) > 0          # relayed entries were compared


@pytest.mark.parametrize("d", [2, 3])
def test_certify_rows_small_equals_numpy_where_sums_overflow(d, numpy_ref):
    """Finite inputs near the largest double: the differences overflow to ±inf, the gaps to NaN
    (inf · 0) and the Euclidean direction to NaN: argmax's choice (its first NaN) is numpy's."""
    rng = np.random.default_rng(60 + d)
    sh = _shape(rng, d, "box")
    nan = 0
    for _ in range(20):
        k = int(rng.integers(1, 8))
        r0 = rng.choice([-1.0, 1.0], d) * 1.5e308
        C = -np.sign(r0) * rng.uniform(0.5, 1.7, (k, d)) * 1e308
        C[rng.random((k, d)) < 0.3] = 1.0
        ages = rng.integers(0, 4, k)
        with np.errstate(all="ignore"):
            got = certify_rows(sh, r0, C, ages, AMIN, DELTA)
            want = numpy_ref(certify_rows, sh, r0, C, ages, AMIN, DELTA)
        for x, y in zip(got, want):
            _same(x, y, "certify_rows, overflow")
        with np.errstate(all="ignore"):
            nan += int(np.isinf(r0 - C).any())          # D = ±inf: NaN gaps (inf · 0) before argmax
    assert nan > 0


def test_small_paths_count_the_compiled_passes_rule_as_the_numpy_path(reference, monkeypatch):
    """The rent-or-buy rule of the compiled passes (``kernels_pass.use``, docs §7.8) sees the same
    calls and cells whether the passes then run small or on numpy: numba is loaded at the same step
    of a run either way (session 9's review: nothing checked that ``Step``'s small branch counts)."""
    from setsynth.runtime import kernels, simulate
    monkeypatch.setattr(kernels, "path", lambda: "numpy")      # count every call (no kernel ran yet)
    monkeypatch.setattr(kernels_pass, "BUDGET", 1 << 62)       # and never switch

    def swept(small: bool):
        monkeypatch.setattr(kernels_pass, "_swept", 0)
        with pytest.MonkeyPatch.context() as m:
            if not small:
                m.setattr(batch, "SMALL_CELLS", 0)
                m.setattr(knowledge, "SMALL", 0)
            simulate(reference.scenario, reference, steps=80, batched=True)
            simulate(reference.scenario, reference, steps=30, batched=False)
        return kernels_pass._swept
    a, b = swept(True), swept(False)
    assert a == b > 0


@pytest.mark.parametrize("d", [2, 3])
def test_bounds_small_equals_numpy_on_flat_shapes_and_infinite_directions(d, numpy_ref):
    """A flat tube (its width 0 along some directions: the zero's sign) and directions with ±inf or
    NaN entries (a NaN projection, which Python's max and min may skip): numpy's bits either way
    (a NaN where numpy has one; a NaN's sign bit is not compared)."""
    rng = np.random.default_rng(70 + d)
    flat = Shape(np.array([[-0.5] + [0.0] * (d - 1), [0.5] + [0.0] * (d - 1), [0.0] * d]))
    for sh in (flat, _shape(rng, d, "box")):
        for _ in range(200):
            k = int(rng.integers(1, 6))
            N = rng.choice([0.0, -0.0, 1.0, -1.0, 0.6, -0.8, np.inf, -np.inf, np.nan], (k, d))
            r = rng.choice([0.0, -0.0, 1.5, -2.0], d)
            Q = rng.choice([0.0, -0.0, 0.25], k)
            with np.errstate(all="ignore"):
                x, y = bounds(sh, r, N, Q), numpy_ref(bounds, sh, r, N, Q)
            m = np.isnan(y)                 # a NaN where numpy has one (its sign bit is the FPU's)
            assert np.array_equal(np.isnan(x), m), "bounds: NaN"
            _same(x[~m], y[~m], "bounds")


def test_certify_rows_and_bounds_other_shapes_go_to_numpy(numpy_ref):
    """Arguments the small paths do not take — one reference row for many rows, scalar ages, scalar
    side arrays — give numpy's broadcast answer, not a shorter or failing one (session 9's review)."""
    rng = np.random.default_rng(80)
    sh = _shape(rng, 2, "box")
    N = np.array([[1.0, 0.0], [0.0, 1.0], [0.6, 0.8]])
    r1 = np.array([[2.0, 3.0]])
    _same(bounds(sh, r1, N, np.zeros(3)), numpy_ref(bounds, sh, r1, N, np.zeros(3)), "bounds (1, d)")
    C = np.array([[3.0, 0.0], [0.0, 3.0], [2.0, 2.0]])
    for r0, ages, sides in ((r1, np.arange(3), None), (np.zeros(2), 1, None),
                            (np.zeros(2), np.arange(3), (np.array([1.0, 0.0]), 0.5, True))):
        got = certify_rows(sh, r0, C, ages, AMIN, DELTA, sides)
        want = numpy_ref(certify_rows, sh, r0, C, ages, AMIN, DELTA, sides)
        for x, y in zip(got, want):
            _same(x, y, "certify_rows")
