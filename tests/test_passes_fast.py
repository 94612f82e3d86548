"""The compiled passes' squared-distance screens (runtime/kernels_pass.py, ``SCREEN0``/``SCREEN1``)
never decide a cell the exact test would decide otherwise.

Cells are placed within a few units in the last place of every radius — the rows' ``reach + δ`` (with
``δ a``), the evidence's ``lim + δ a``, the relay's radius — on both sides, in generic directions
(the squared distance and its root both round): the compiled selections must be numpy's, bit for bit,
and the band must hold cells that pass and cells that fail each test. Skipped without numba.
"""
from __future__ import annotations

import numpy as np
import pytest

from setsynth.runtime import kernels, kernels_pass
from setsynth.runtime.batch import evidence_limit, evidence_pass, relay_pass, rows_pass
from setsynth.runtime.separation import Shape

pytestmark = pytest.mark.skipif(not kernels.enabled(), reason="numba not installed (extra 'fast')")

DELTA, REACH, COMM, RELAY_R, RELAY_AGE = 0.3219820145537252, 2.2, 10.0, 112.0, 20


def _near(rng, base, dist, k, d):
    """k points at ``dist`` (k,) from ``base`` (d,) in random directions, moved by up to ±8 ulps of dist."""
    u = rng.normal(size=(k, d))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    r = dist + rng.integers(-8, 9, k) * np.spacing(dist)
    return base + u * r[:, None]


@pytest.mark.parametrize("d,seed", [(2, 0), (3, 1), (2, 2)])
def test_screens_decide_like_the_exact_tests(d, seed, monkeypatch):
    rng = np.random.default_rng(seed)
    n, K, t = 6, 600, 40
    sh = Shape(rng.normal(size=(8, d)))
    lim = evidence_limit(sh, sh.radius, COMM)
    R = rng.uniform(-50, 50, (n, d))
    Rn = R + rng.uniform(-DELTA, DELTA, (n, d)) / np.sqrt(d)
    ts = rng.integers(-1, t + 1, (n, K))
    fz = np.where(rng.random((n, K)) < 0.3, rng.integers(-1, t + 3, (n, K)), -1).astype(np.int32)
    age = np.maximum(t - np.maximum(ts, fz), 0)
    C = np.empty((n, K, d))
    kind = rng.integers(0, 3, (n, K))
    for a in range(n):
        for kk, base, dist in ((0, R[a], REACH + DELTA + DELTA * age[a]), (1, Rn[a], lim + DELTA * age[a]),
                               (2, Rn[a], np.full(K, RELAY_R))):
            m = kind[a] == kk
            C[a, m] = _near(rng, base, dist[m], int(m.sum()), d)
    ts[kind == 2] = np.maximum(ts[kind == 2], t - RELAY_AGE)          # fresh: the distance decides
    uid = np.argsort(rng.random((n, K)), axis=1) + 1
    sa = rng.normal(size=(n, K, d))
    sa /= np.linalg.norm(sa, axis=2, keepdims=True)
    tab = (uid, C, ts, fz, sa, rng.normal(size=(n, K)), np.full((n, K), -1, np.int32))
    cnt = np.full(n, K, np.int64)
    monkeypatch.setattr(kernels_pass, "use", lambda cells: False)
    ref = rows_pass(t, R, *tab, sh, DELTA, REACH, 0.5)
    got = rows_pass(t, R, *tab, sh, DELTA, REACH, 0.5, cnt=cnt, compiled=True, order=kernels_pass.Order())
    for f in ("A", "c", "ids", "ages", "G", "g", "N", "Q", "keep", "off"):
        assert np.array_equal(getattr(ref, f), getattr(got, f)), f
    ev = evidence_pass(t, Rn, *tab, ref, sh, DELTA, sh.radius, COMM)
    own = rng.integers(0, 1000, n)
    M, roff = relay_pass(t, Rn, *tab, RELAY_R, RELAY_AGE, own=own)
    *far, _, roff_k, Mk = kernels_pass.after_select(
        t, Rn, tab, cnt, ref.keep, ref.off, sh.hull_vertices, DELTA, lim, RELAY_R, max(t - RELAY_AGE, 0), 10 ** 6,
        True, True, kernels_pass.Order(), own)
    for x, y in zip(ev, evidence_pass(t, Rn, *tab, ref, sh, DELTA, sh.radius, COMM, far=far)):
        assert np.array_equal(x, y)
    # the relay with no window (rmax beyond every count): every eligible cell, against numpy's filter
    dist = np.sqrt(((C - Rn[:, None]) ** 2).sum(-1))
    elig = (dist <= RELAY_R) & (ts >= t - RELAY_AGE)
    assert np.array_equal(np.diff(roff_k), elig.sum(1))
    cols = [np.flatnonzero(elig[a])[np.argsort(uid[a, elig[a]])] for a in range(n)]
    assert np.array_equal(Mk[:, 0], np.concatenate([uid[a, c] for a, c in enumerate(cols)]))
    *_, roff_w, Mw = kernels_pass.after_select(
        t, Rn, tab, cnt, ref.keep, ref.off, sh.hull_vertices, DELTA, lim, RELAY_R, max(t - RELAY_AGE, 0), 16,
        True, True, kernels_pass.Order(), own)
    assert np.array_equal(M, Mw) and np.array_equal(roff, roff_w)
    # the guard's power: the band holds cells on both sides of every test
    v = np.sqrt(((C - R[:, None]) ** 2).sum(-1)) - DELTA * age
    for m, inside in ((kind == 0, v <= REACH + DELTA), (kind == 1, dist <= lim + DELTA * age),
                      (kind == 2, dist <= RELAY_R)):
        assert (m & inside).sum() > 20 and (m & ~inside).sum() > 20
