"""The compiled passes (runtime/kernels_pass.py) against the numpy passes, bit for bit.

Random compact tables — 2-D and 3-D, explicit columns in unsorted id order, pads, implicit-like
cells (ts = fz = su = −1), hold promises past the step (fz > ts, ages clipped at 0), side promises
valid and expired, rows with more than RELAY_MAX eligible relays — with cells placed *exactly* on
every radius (the rows' ``reach + δ``, the evidence's ``lim + δ a``, the relay's radius and its
oldest step): both paths must select the same cells, in the same order, with the same ages, rows
and bounds (``np.array_equal`` on every output). Skipped without numba (the extra ``fast``).
"""
from __future__ import annotations

import numpy as np
import pytest

from setsynth.runtime import kernels, kernels_pass
from setsynth.runtime.batch import Rows, evidence_limit, evidence_pass, relay_pass, rows_pass
from setsynth.runtime.knowledge import PAD, RELAY_MAX, Work, relay_select
from setsynth.runtime.separation import Shape

pytestmark = pytest.mark.skipif(not kernels.enabled(), reason="numba not installed (extra 'fast')")

DELTA, REACH, COMM, RELAY_R, RELAY_AGE = 0.5, 4.5, 10.0, 7.0, 3


def _shape(d):
    """A box whose corners have an exact norm (1.25 in 2-D, 0.75 in 3-D), plus an interior point:
    the evidence radius lim = COMM + 2 · radius + 1 is then exact, and so are the ties on it."""
    half = [0.75, 1.0] if d == 2 else [0.25, 0.5, 0.5]
    V = np.array(np.meshgrid(*[[-h, h] for h in half])).reshape(d, -1).T
    return Shape(np.vstack([V, np.zeros((1, d))]))


def _tables(rng, n, K, d, t, L=300):
    """Random compact tables (n, K): ``(uid, C, ts, fz, sa, sb, su), cnt, R, Rn, shape`` with ties."""
    sh = _shape(d)
    lim = evidence_limit(sh, sh.radius, COMM)
    cnt = rng.integers(0, K + 1, n)
    cnt[0], cnt[-1] = K, 0                                      # a full row and an empty one
    uid = np.full((n, K), -1, np.int64)
    C = np.full((n, K, d), PAD)
    ts, fz, su = (np.full((n, K), -1, np.int64) for _ in range(3))
    fz, su = fz.astype(np.int32), su.astype(np.int32)           # (the Store's dtypes)
    sa, sb = np.zeros((n, K, d)), np.zeros((n, K))
    R = rng.integers(-8, 9, (n, d)) * 0.25                      # on a grid: the offsets below are exact
    Rn = R + rng.integers(-1, 2, (n, d)) * 0.25
    lo = max(t - RELAY_AGE, 0)
    for a in range(n):
        k = cnt[a]
        uid[a, :k] = rng.choice(np.arange(1, L + 1), k, replace=False)     # unsorted ids
        if a % 2:                                               # runs of sorted ids, as appended
            cut = np.sort(rng.choice(np.arange(1, k), min(3, max(k - 1, 0)), replace=False)) if k > 2 else []
            for s in np.split(np.arange(k), cut):
                uid[a, s] = np.sort(uid[a, s])
        ts[a, :k] = rng.integers(-1, t + 1, k)
        fz[a, :k] = np.where(rng.random(k) < 0.3, rng.integers(-1, t + 4, k), -1)   # fz > ts, even > t
        su[a, :k] = np.where(rng.random(k) < 0.5, rng.integers(t - 2, t + 3, k), -1)  # valid or expired
        ax = rng.normal(size=(k, d))
        sa[a, :k] = ax / np.linalg.norm(ax, axis=1, keepdims=True)
        sb[a, :k] = rng.normal(size=k)
        age = np.maximum(t - np.maximum(ts[a, :k], fz[a, :k]), 0)
        off = rng.normal(size=(k, d)) * rng.choice([2.0, 6.0, 15.0], (k, 1))       # generic cells
        kind = rng.integers(0, 6, k)
        e = np.eye(d)[rng.integers(0, d, k)] * rng.choice([-1.0, 1.0], (k, 1))    # an axis, exact
        base = np.where(kind[:, None] >= 3, Rn[a], R[a])
        tie = {1: REACH + DELTA + DELTA * age, 2: REACH + DELTA + DELTA * age + 0.25,   # the rows' radius
               3: lim + DELTA * age, 4: np.full(k, RELAY_R), 5: lim + DELTA * age + 0.25}  # far, relay
        for kk, dist in tie.items():
            m = kind == kk
            off[m] = e[m] * dist[m][:, None]
        C[a, :k] = base + off
        near = kind == 4                                        # relay ties: also on the oldest step
        ts[a, :k][near] = np.where(rng.random(near.sum()) < 0.5, lo, rng.integers(lo - 1, t + 1, near.sum()))
    # a row with more than RELAY_MAX eligible relays (fresh, within the relay radius)
    a, k = 0, cnt[0]
    many = np.arange(min(k, RELAY_MAX + 9))
    C[a, many] = Rn[a] + rng.uniform(-2, 2, (len(many), d))
    ts[a, many] = rng.integers(lo, t + 1, len(many))
    return (uid, C, ts, fz, sa, sb, su), cnt, R, Rn, sh


def _force(monkeypatch, on: bool):
    monkeypatch.setattr(kernels_pass, "use", lambda cells: on)


def _rows_equal(x, y):
    for f in ("A", "c", "ids", "ages", "G", "g", "N", "Q", "keep", "off"):
        assert np.array_equal(getattr(x, f), getattr(y, f)), f


CASES = [(2, 9, 40, 7, 0), (2, 12, 64, 30, 1), (3, 8, 48, 5, 2), (3, 11, 33, 12, 3)]


@pytest.mark.parametrize("d,n,K,t,seed", CASES)
def test_rows_pass_compiled_equals_numpy(d, n, K, t, seed, monkeypatch):
    rng = np.random.default_rng(seed)
    tab, cnt, R, _, sh = _tables(rng, n, K, d, t)
    _force(monkeypatch, False)
    ref = rows_pass(t, R, *tab, sh, DELTA, REACH, 0.5)
    with_work = rows_pass(t, R, *tab, sh, DELTA, REACH, 0.5, Work((n, K)))
    _rows_equal(ref, with_work)
    order = kernels_pass.Order()
    for c, o in ((None, None), (cnt, None), (cnt, order), (cnt, order)):     # (the order: made, then kept)
        got = rows_pass(t, R, *tab, sh, DELTA, REACH, 0.5, cnt=c, compiled=True, order=o)
        _rows_equal(ref, got)
    # the guard's power: cells exactly on the radius selected, their ids not in column order
    uid, C, ts, fz = tab[:4]
    age = np.maximum(t - np.maximum(ts, fz), 0)
    dist = np.sqrt(((C - R[:, None]) ** 2).sum(-1))
    on = dist - DELTA * age == REACH + DELTA
    assert (on & ref.keep).sum() >= 3 and (age[ref.keep] > 0).any()
    assert any(np.any(np.diff(uid[a, :cnt[a]]) < 0) and ref.off[a + 1] - ref.off[a] > 1 for a in range(n))
    # one agent at a time (the agent-by-agent path): its part of the team's, bit for bit
    for k in range(n):
        one = rows_pass(t, R[k:k + 1], *(x[k:k + 1] for x in tab), sh, DELTA, REACH, 0.5, compiled=True)
        for x, y in zip(one.of(0), ref.of(k)):
            assert np.array_equal(x, y)


@pytest.mark.parametrize("d,n,K,t,seed", CASES)
def test_evidence_and_relay_compiled_equal_numpy(d, n, K, t, seed, monkeypatch):
    rng = np.random.default_rng(10 + seed)
    tab, cnt, R, Rn, sh = _tables(rng, n, K, d, t)
    _force(monkeypatch, False)
    work = Work((n, K))
    rows = rows_pass(t, R, *tab, sh, DELTA, REACH, 0.5, work)
    ref = evidence_pass(t, Rn, *tab, rows, sh, DELTA, sh.radius, COMM, work)
    assert all(np.array_equal(x, y) for x, y in zip(ref, evidence_pass(t, Rn, *tab, rows, sh, DELTA, sh.radius,
                                                                       COMM)))
    own = rng.integers(0, 3 * K, n)             # the agents' own ids: the relay window's stagger
    M, roff = relay_pass(t, Rn, *tab, RELAY_R, RELAY_AGE, own=own)
    lim = evidence_limit(sh, sh.radius, COMM)
    order = kernels_pass.Order()
    for c, o in ((None, None), (cnt, order), (cnt, order)):
        *far, cr, roff_k, Mk = kernels_pass.after_select(
            t, Rn, tab, kernels_pass.full_counts((n, K)) if c is None else c, rows.keep, rows.off,
            sh.hull_vertices, DELTA, lim, RELAY_R, max(t - RELAY_AGE, 0), RELAY_MAX, True, True, o, own)
        got = evidence_pass(t, Rn, *tab, rows, sh, DELTA, sh.radius, COMM, far=far)
        for f, x, y in zip(("ids", "bound", "ages", "off", "agent"), ref, got):
            assert np.array_equal(x, y), f
        assert np.array_equal(M, Mk) and np.array_equal(roff, roff_k)
    _force(monkeypatch, True)                   # the same, through the functions' own size rule
    for x, y in zip(ref, evidence_pass(t, Rn, *tab, rows, sh, DELTA, sh.radius, COMM, cnt=cnt)):
        assert np.array_equal(x, y)
    A1, c1 = relay_select(t, Rn, tab[1], tab[2], RELAY_R, RELAY_AGE, uid=tab[0], own=own)
    _force(monkeypatch, False)
    A0, c0 = relay_select(t, Rn, tab[1], tab[2], RELAY_R, RELAY_AGE, uid=tab[0], own=own)
    assert np.array_equal(A0, A1) and np.array_equal(c0, c1)
    # the guard's power: ties on the far radius and the relay's, a window in use, far ids unsorted
    uid, C, ts, fz = tab[:4]
    age = np.maximum(t - np.maximum(ts, fz), 0)
    dist = np.sqrt(((C - Rn[:, None]) ** 2).sum(-1))
    far = (dist <= lim + DELTA * age) & ~rows.keep
    assert ((dist == lim + DELTA * age) & far).sum() >= 2 and len(ref[0]) > rows.off[-1]
    elig = (dist <= RELAY_R) & (ts >= max(t - RELAY_AGE, 0))
    assert ((dist == RELAY_R) & elig).any() and ((ts == max(t - RELAY_AGE, 0)) & elig).any()
    assert elig.sum(1).max() > RELAY_MAX and np.diff(roff).max() == RELAY_MAX


@pytest.mark.parametrize("d", [2, 3])
def test_far_bounds_bits_on_many_generic_cells(d, monkeypatch):
    """Thousands of far cells in generic directions, a tube as wide as the distances (its width's
    last bits survive in the bound): the kernel's bounds are numpy's, bit for bit (a dot product
    summed in another order, or a contracted multiply-add, shows here)."""
    rng = np.random.default_rng(20 + d)
    n, K, t = 40, 150, 6
    sh = Shape(rng.normal(size=(12, d)) * 3.0)
    lim = evidence_limit(sh, sh.radius, 1.0)
    R = rng.uniform(-5, 5, (n, d))
    u = rng.normal(size=(n, K, d))
    C = R[:, None] + u / np.linalg.norm(u, axis=2, keepdims=True) * rng.uniform(0.1, lim, (n, K, 1))
    ts = rng.integers(t - 3, t + 1, (n, K))
    fz = np.full((n, K), -1, np.int32)
    uid = np.argsort(rng.random((n, K)), axis=1) + 1
    tab = (uid, C, ts, fz, np.zeros((n, K, d)), np.zeros((n, K)), np.full((n, K), -1, np.int32))
    keep = np.zeros((n, K), bool)
    rows = Rows(*(np.zeros(0, np.int64),) * 4, np.zeros((0, d)), np.zeros(0), np.zeros((0, d)), np.zeros(0), keep)
    far = kernels_pass.after_select(t, R, tab, kernels_pass.full_counts((n, K)), keep, rows.off,
                                    sh.hull_vertices, DELTA, lim, 0.0, 0, 0, True, False)[:5]
    assert len(far[0]) > 5000
    _force(monkeypatch, False)
    ids, b, ag, off, A = evidence_pass(t, R, *tab, rows, sh, DELTA, sh.radius, 1.0)
    ids_k, b_k, ag_k, off_k, A_k = evidence_pass(t, R, *tab, rows, sh, DELTA, sh.radius, 1.0, far=far)
    for x, y in ((ids, ids_k), (b, b_k), (ag, ag_k), (off, off_k), (A, A_k)):
        assert np.array_equal(x, y)


def _after(t, Rn, tab, cnt, rows, sh, own, order):
    """The compiled evidence and relay (``batch.Step.after``'s call) with ``order``."""
    lim = evidence_limit(sh, sh.radius, COMM)
    *far, cr, roff, M = kernels_pass.after_select(t, Rn, tab, cnt, rows.keep, rows.off, sh.hull_vertices, DELTA,
                                                  lim, RELAY_R, max(t - RELAY_AGE, 0), RELAY_MAX, True, True,
                                                  order, own)
    return evidence_pass(t, Rn, *tab, rows, sh, DELTA, sh.radius, COMM, far=far), M, roff


def test_a_stale_order_is_caught(monkeypatch):
    """An :class:`~.kernels_pass.Order` whose rows are out of id order (a row reordered other than by
    appending) still gives the numpy selection: the rows' sweep does not use it, the evidence and
    relay sweep checks it and sorts such a row again."""
    rng = np.random.default_rng(7)
    t = 9
    tab, cnt, R, Rn, sh = _tables(rng, 6, 40, 2, t)
    own = rng.integers(0, 100, 6)
    _force(monkeypatch, False)
    ref = rows_pass(t, R, *tab, sh, DELTA, REACH, 0.5)
    ev = evidence_pass(t, Rn, *tab, ref, sh, DELTA, sh.radius, COMM)
    M, roff = relay_pass(t, Rn, *tab, RELAY_R, RELAY_AGE, own=own)
    order = kernels_pass.Order()
    _after(t, Rn, tab, cnt, ref, sh, own, order)
    perm, pc = order.arrays(6, 40)
    for a in range(6):                                       # every row's order wrong, its columns kept
        perm[a, :cnt[a]] = perm[a, :cnt[a]][::-1].copy()
    assert any(np.any(np.diff(tab[0][a, perm[a, :cnt[a]]]) < 0) for a in range(6))
    _rows_equal(ref, rows_pass(t, R, *tab, sh, DELTA, REACH, 0.5, cnt=cnt, compiled=True, order=order))
    got, Mk, roff_k = _after(t, Rn, tab, cnt, ref, sh, own, order)
    assert all(np.array_equal(x, y) for x, y in zip(ev, got))
    assert np.array_equal(M, Mk) and np.array_equal(roff, roff_k) and np.diff(roff).max() == RELAY_MAX
    for a in range(6):                                       # (and the order is in id order again)
        assert np.all(np.diff(tab[0][a, perm[a, :cnt[a]]]) > 0)


def test_an_order_that_lost_a_column_raises(monkeypatch):
    rng = np.random.default_rng(9)
    tab, cnt, R, Rn, sh = _tables(rng, 6, 40, 2, 9)
    _force(monkeypatch, False)
    rows = rows_pass(9, R, *tab, sh, DELTA, REACH, 0.5)
    order = kernels_pass.Order()
    _after(9, Rn, tab, cnt, rows, sh, None, order)
    perm, _ = order.arrays(6, 40)
    perm[0, 1] = perm[0, 0]                                  # a column twice, another missing
    with pytest.raises(RuntimeError, match="not a permutation"):
        _after(9, Rn, tab, cnt, rows, sh, None, order)


def test_the_order_follows_appended_columns(monkeypatch):
    """Columns appended between calls (as ``Store.insert`` does) are merged into the kept order."""
    rng = np.random.default_rng(8)
    tab, cnt, R, Rn, sh = _tables(rng, 7, 50, 3, 6)
    _force(monkeypatch, False)
    order = kernels_pass.Order()
    for frac in (0.3, 0.6, 1.0):
        part = np.minimum(cnt, np.ceil(frac * cnt).astype(np.int64))
        tp = tuple(x.copy() for x in tab)
        pad = np.arange(50)[None] >= part[:, None]
        tp[0][pad], tp[1][pad], tp[2][pad] = -1, PAD, -1
        ref = rows_pass(6, R, *tp, sh, DELTA, REACH, 0.5)
        _rows_equal(ref, rows_pass(6, R, *tp, sh, DELTA, REACH, 0.5, cnt=part, compiled=True, order=order))
        perm, pc = order.arrays(7, 50)
        assert np.array_equal(pc, part)
        for a in range(7):
            assert np.all(np.diff(tp[0][a, perm[a, :part[a]]]) > 0)


@pytest.mark.parametrize("batched", [True, False])
def test_whole_reference_mission_on_the_kernels_is_the_numpy_run(reference, monkeypatch, batched):
    """Every pass compiled from the first step (the size rule forced) against the numpy run."""
    from test_scale import _same

    from setsynth.runtime import simulate
    _force(monkeypatch, False)
    a = simulate(reference.scenario, reference, steps=150, delay=1, drop=0.1)
    _force(monkeypatch, True)
    calls = []
    monkeypatch.setattr(kernels_pass, "after_select", lambda *x, f=kernels_pass.after_select, **kw: calls.append(1)
                        or f(*x, **kw))
    b = simulate(reference.scenario, reference, steps=150, delay=1, drop=0.1, batched=batched)
    _same(a, b)
    assert calls and len(a.safety)


def test_size_rule(monkeypatch):
    monkeypatch.setattr(kernels, "_USED", False)
    monkeypatch.setattr(kernels_pass, "_swept", 0)
    assert not kernels_pass.use(kernels_pass.MIN_CELLS - 1)
    assert kernels_pass.use(kernels_pass.MIN_CELLS)
    small = 1000
    for _ in range(kernels_pass.BUDGET // small - kernels_pass.MIN_CELLS // small):
        assert not kernels_pass.use(small)
    assert kernels_pass.use(small)                        # the budget swept on numpy: load them
    monkeypatch.setattr(kernels_pass, "_swept", 0)
    monkeypatch.setattr(kernels, "_USED", True)              # loaded already: every size
    assert kernels_pass.use(1)
    monkeypatch.setenv("SETSYNTH_JIT", "0")
    assert not kernels_pass.use(10 ** 9)
