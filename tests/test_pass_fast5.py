"""Session 10's passes (runtime/kernels_pass.py) against the code they replace, bit for bit.

* the selection kernels ``_rows_select`` and ``_after_select`` (loops without branches over a row,
  the exact tests of every cell) against the kernels of main 81465ed, kept verbatim in
  ``tests/_passes_v0.py`` (run as Python), on random compact tables with cells exactly on every
  radius (``test_pass_kernels._tables``), pads, 2-D and 3-D, explicit and unknown column counts, an
  Order made afresh, kept, and stale;
* the compiled rows (``kernels_pass.certify``) against :func:`~.separation.certify_rows` (numpy) and
  :func:`~.separation.certify_list`, with ties between the candidate directions and the Euclidean
  one, centres on the reference, side promises valid and expired (with ties of their gaps), a flat
  tube and a NaN side axis (those rows from the numpy code).

Bits are compared as int64 views (a zero's sign and a NaN's payload count). Skipped without numba.
"""
from __future__ import annotations

import numpy as np
import pytest
from _passes_v0 import after_select_v0, rows_select_v0
from test_pass_kernels import COMM, DELTA, REACH, RELAY_AGE, RELAY_R, _tables

from setsynth.runtime import kernels, kernels_pass
from setsynth.runtime.batch import evidence_limit
from setsynth.runtime.knowledge import RELAY_MAX
from setsynth.runtime.separation import Shape, certify_list, certify_rows, rowdot, rownorm

pytestmark = pytest.mark.skipif(not kernels.enabled(), reason="numba not installed (extra 'fast')")


def _bits(x):
    x = np.ascontiguousarray(x)
    return x.view(np.int64) if x.dtype == np.float64 else x


def _same(x, y):
    return x.shape == y.shape and x.dtype == y.dtype and np.array_equal(_bits(x), _bits(y))


def _ordered_alike(uid, p0, p1):
    """Two Orders with the same ids in every place (the pads' order among themselves, ties of id −1
    that numpy's and numba's argsort break differently, aside)."""
    return _same(np.take_along_axis(uid, p0.astype(np.int64), 1), np.take_along_axis(uid, p1.astype(np.int64), 1))


CASES = [(2, 9, 40, 7, 0), (2, 12, 64, 30, 1), (3, 8, 48, 5, 2), (3, 11, 33, 12, 3), (2, 6, 50, 0, 4)]


def _orders(n, K, uid, cnt, stale):
    """Two equal Orders (perm, pc) for the old and the new kernel: afresh, or brought up to date and
    then (``stale``) every row reversed (a row's order wrong, its columns kept)."""
    perm, pc = np.zeros((n, K), np.int32), np.zeros(n, np.int64)
    if stale:
        kernels_pass._link()
        kernels_pass._order_update(uid, cnt, perm, pc)
        for a in range(n):
            perm[a, :cnt[a]] = perm[a, :cnt[a]][::-1].copy()
    return (perm, pc), (perm.copy(), pc.copy())


@pytest.mark.parametrize("d,n,K,t,seed", CASES)
@pytest.mark.parametrize("counts", ["explicit", "unknown", "stale"])
def test_selection_kernels_equal_the_old_ones(d, n, K, t, seed, counts):
    rng = np.random.default_rng(40 + seed)
    tab, cnt, R, Rn, sh = _tables(rng, n, K, d, t)
    uid, C, ts, fz, sa, sb, su = tab
    if counts == "unknown":                                   # pads swept: their ids −1 sort first
        cnt = kernels_pass.full_counts((n, K))
    kernels_pass._link()
    # the rows
    (p0, q0), (p1, q1) = _orders(n, K, uid, cnt, counts == "stale")
    k0, k1 = np.ones((n, K), bool), np.ones((n, K), bool)
    old = rows_select_v0(t, R, C, ts, fz, uid, cnt, p0, q0, DELTA, REACH + DELTA, k0)
    new = kernels_pass._rows_select(t, R, C, ts, fz, uid, cnt, p1, q1, DELTA, REACH + DELTA, k1)
    assert all(_same(x, y) for x, y in zip(old, new)) and _same(k0, k1)
    assert _same(q0, q1) and _ordered_alike(uid, p0, p1)
    A, c, ag, off = new
    # the evidence's far cells and the relay, both, and each alone (relay_select's call: no keep)
    lim = evidence_limit(sh, sh.radius, COMM)
    lo = max(t - RELAY_AGE, 0)
    own = rng.integers(0, 3 * K, n)
    for do_far, do_relay, rmax in ((True, True, RELAY_MAX), (True, True, 4), (True, False, 1), (False, True, 3)):
        (p0, q0), (p1, q1) = _orders(n, K, uid, cnt, counts == "stale")
        keep = k1 if do_far else np.zeros((1, 1), bool)
        args = (t, Rn, C, ts, fz, sa, sb, su, uid, cnt)
        rest = (keep, off, sh.hull_vertices, DELTA, lim, RELAY_R, lo, rmax, do_far, do_relay, own)
        old = after_select_v0(*args, p0, q0, *rest)
        new = kernels_pass._after_select(*args, p1, q1, *rest)
        foff = old[4]
        far = np.array([e for a in range(n) for e in range(off[a + 1] + foff[a], off[a + 1] + foff[a + 1])], np.int64)
        for x, y in zip(old[:4], new[:4]):                   # (the rows' slots are left unset: not compared)
            assert len(x) == len(y) and _same(x[far], y[far])
        assert all(_same(x, y) for x, y in zip(old[4:], new[4:]))
        assert _ordered_alike(uid, p0, p1)
        if do_far and do_relay and counts == "explicit":
            # the guard's power: far cells and relays, a window in use, rows re-sorted when stale
            assert len(far) > 5 and np.diff(new[6]).max() == min(rmax, np.diff(old[6]).max()) and len(new[5])
    if counts == "stale":
        assert any(np.any(np.diff(uid[a, perm[a, :cnt[a]]]) < 0) for perm in [_orders(n, K, uid, cnt, True)[0][0]]
                   for a in range(n))


def _gap_ties(sh, d):
    """Offsets D = r0 − c on a grid of eighths whose Euclidean gap D·E − σ(E) equals the best candidate's
    D·w − σ(w) exactly, with E not that candidate (computed with certify_rows' own arithmetic)."""
    g = np.arange(-24, 25) / 8.0
    D = np.array(np.meshgrid(*[g] * d)).reshape(d, -1).T
    D = D[rownorm(D) > 1e-12]
    E = D / rownorm(D)[:, None]
    gapW = rowdot(D[:, None, :], sh.W[None]) - sh.sigW[None]
    best = np.argmax(gapW, axis=1)
    tie = (rowdot(D, E) - sh.width(E) == gapW[np.arange(len(D)), best]) & ~np.all(E == sh.W[best], axis=1)
    return D[tie]


def _certify_case(rng, d, k, flat=False):
    """Rows with ties: references, centres, ages and side promises (k,) for :func:`certify_rows`."""
    if flat:                                                  # a segment: zero width across it
        V = np.zeros((3, d))
        V[:, 0] = [-0.5, 0.0, 0.5]
    else:
        half = [0.75, 1.0] if d == 2 else [0.25, 0.5, 0.5]
        V = np.array(np.meshgrid(*[[-h, h] for h in half])).reshape(d, -1).T
    sh = Shape(V)
    r0 = rng.integers(-6, 7, (k, d)) * 0.5                    # (dyadic: the arithmetic below exact)
    kind = rng.integers(0, 6, k)
    D = rng.normal(size=(k, d)) * 4.0                         # generic
    axis = np.eye(d)[rng.integers(0, d, k)] * rng.choice([-3.0, 3.0], (k, 1))
    D[kind == 1] = axis[kind == 1]                            # along an axis: E is that candidate
    ties = _gap_ties(sh, d)
    D[kind == 2] = ties[rng.integers(0, len(ties), (kind == 2).sum())]     # E's gap = the best candidate's
    D[kind == 3] = 0.0                                        # on the reference (‖D‖ <= 1e-12: W[0])
    D[kind == 4] = axis[kind == 4]
    C = r0 - D
    ages = rng.integers(0, 6, k)
    S = rng.normal(size=(k, d))
    S /= np.linalg.norm(S, axis=1, keepdims=True)
    b = rng.normal(size=k) * 3
    valid = rng.random(k) < 0.6
    # kind 4: a side along another axis whose gap at r0 equals the disk row's (N = the axis, exact)
    m = np.flatnonzero(kind == 4)
    N = axis[m] / 3.0
    Ns = np.roll(N, 1, axis=1)
    gap_d = rowdot(N, r0[m]) - (rowdot(N, C[m]) + DELTA * ages[m]) - sh.width(N)
    S[m], b[m], valid[m] = -Ns, gap_d - rowdot(Ns, r0[m]) + sh.width(Ns), True
    assert np.array_equal(rowdot(Ns, r0[m]) + b[m] - sh.width(Ns), gap_d)
    return sh, r0, C, ages, S, b, valid, kind


@pytest.mark.parametrize("d,seed,flat", [(2, 0, False), (3, 1, False), (2, 2, True), (3, 3, False)])
def test_compiled_rows_equal_certify_rows(d, seed, flat):
    rng = np.random.default_rng(60 + seed)
    k = 300
    sh, r0, C, ages, S, b, valid, kind = _certify_case(rng, d, k, flat)
    if seed == 3:                           # not finite: those rows from numpy (argmax's first NaN)
        C[5, 0] = np.inf
        S[6] = np.nan
        valid[6] = True
    # the tables: one agent per row (A = rows, c = 0), su >= t where the promise is valid
    t = 10
    Ct, sat = C[:, None].copy(), S[:, None].copy()
    sbt, sut = b[:, None].copy(), np.where(valid, t, t - 1)[:, None].astype(np.int32)
    A, c = np.arange(k), np.zeros(k, np.int64)
    with np.errstate(invalid="ignore"):     # (the row with an infinite centre)
        got = kernels_pass.certify(sh, t, r0, (Ct, sat, sbt, sut), A, c, ages, 0.5, DELTA)
        ref = certify_rows(sh, r0, C, ages, 0.5, DELTA, (S, b, valid))
        N, Q, rhs = certify_list(sh, r0.tolist(), C.tolist(), ages.tolist(), 0.5, DELTA,
                                 (S.tolist(), b.tolist(), valid.tolist()))
    for x, y in zip(ref, got):
        assert _same(x, y)
    if not flat and seed != 3:                               # (the list code's NaN and flat paths: numpy's)
        assert _same(np.array(N, float), got[2]) and _same(np.array(Q, float), got[3])
    # the guard's power: the Euclidean direction, a candidate and a side promise each chosen; the
    # ties (the Euclidean gap = the best candidate's: E taken; the side's = the disk's: the disk's)
    n_ = got[2]
    useS = valid & np.all(n_ == -S, axis=1)
    isW = np.array([any(np.array_equal(x, w) for w in sh.W) for x in n_])
    assert useS.sum() > 5 and (isW & ~useS).sum() > 5 and (~isW & ~useS).sum() > 5
    assert ((kind == 2) & ~isW).sum() > 5 and not useS[kind == 4].any() and (kind == 4).sum() > 5
    odd = kernels_pass._certify(t, r0, Ct, sat, sbt, sut, A, c, ages, sh.W, sh.sigW, sh.hull_vertices, 0.5, DELTA,
                                1e-6)[3]
    assert odd.any() == (flat or seed == 3)


def test_certify_on_a_team_selection(monkeypatch):
    """rows_pass's compiled path (rows_select, then certify on its cells): numpy's Rows, and no row left
    to the numpy fallback on ordinary tables."""
    from test_pass_kernels import _rows_equal

    from setsynth.runtime.batch import rows_pass
    rng = np.random.default_rng(70)
    tab, cnt, R, _, sh = _tables(rng, 14, 60, 2, 9)
    monkeypatch.setattr(kernels_pass, "use", lambda cells: False)
    ref = rows_pass(9, R, *tab, sh, DELTA, REACH, 0.5)
    calls = []
    monkeypatch.setattr("setsynth.runtime.separation.certify_rows",
                        lambda *a, **k: calls.append(1) or certify_rows(*a, **k))
    got = rows_pass(9, R, *tab, sh, DELTA, REACH, 0.5, cnt=cnt, compiled=True, order=kernels_pass.Order())
    _rows_equal(ref, got)
    assert not calls and len(ref.A) > 20


def test_evidence_memory_and_rows_across_paths():
    """safety.Evidence's small path keeps its pair memory as a dict and its rows as tuples between
    steps; the arrays are made when read. Steps alternating between the small and the numpy path,
    the memory and rows read at some steps and not others: the all-numpy run's rows and memory."""
    from setsynth.runtime import safety
    sh = Shape(np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]]))
    L = 6
    rng = np.random.default_rng(80)
    ids = sorted(rng.choice(np.arange(1, 40), L, replace=False).tolist())
    starts = {u: rng.uniform(0, 5, 2) for u in ids}
    mixed, ref = safety.Evidence(ids, starts, sh, 2.0), safety.Evidence(ids, starts, sh, 2.0)
    ref._py = False
    allp = np.array([(a, b) for a in range(L) for b in range(a + 1, L)], np.int64)
    small = 0
    for t in range(30):
        E = int(rng.integers(0, 4 * L))
        A = np.sort(rng.integers(0, L, E))
        other = (A + rng.integers(1, L, E)) % L
        flat = (A, np.asarray(ids)[other], np.round(rng.uniform(-1, 2, E), 1), rng.integers(0, 4, E))
        recs = [{"action": "dmpc" if m else "hold"} for m in rng.random(L) < 0.7]
        pairs = allp[rng.random(len(allp)) < 0.6]
        mixed._py = t % 5 not in (2, 3)                      # the numpy path at some steps
        small += mixed._py
        for ev in (mixed, ref):
            ev.step(t, None, recs, flat, pairs=pairs)
        if t % 4 == 0:                                       # read now (made from the dict), or later
            assert _same(mixed.key, ref.key) and _same(mixed.bound, ref.bound)
        if t % 7 == 0:
            assert sum(map(len, mixed.rows)) == sum(map(len, ref.rows))
    assert _same(mixed.table(), ref.table()) and small > 15
    for f in ("key", "bound", "by", "age"):
        assert _same(getattr(mixed, f), getattr(ref, f)), f
    assert mixed.last == ref.last
