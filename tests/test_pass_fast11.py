"""Round 11's small-pass shortcuts (issue 9) against the code they replace, kept here.

``batch.Step.after``'s small path reuses the tables ``_rows_small`` listed, its ages and its rows'
fields as lists (instead of listing the tables and the rows again and recomputing the ages), and
``_relay_small`` packs the relayed rows with one gather of the tables (instead of a Python row per
entry). Both must give the same bits. (``separation.certify_list``'s cached (w, σ(w)) tuples:
test_small_passes.py's certify tests against the numpy code.)
"""
from __future__ import annotations

import numpy as np
import pytest
from test_small_passes import AMIN, COMM, DELTA, RADIUS, REACH, _same, _shape, _tables

from setsynth.runtime import batch, kernels_pass
from setsynth.runtime.batch import _ages, _evidence_small, _relay_small, evidence_limit, rows_pass
from setsynth.runtime.knowledge import _dists, _relay_cols


def _relay_small_lists(t, tl, dist, radius, max_age, own, rmax, d):
    """The replaced packing (session 10): one Python row per relayed entry, from the listed tables."""
    uidl, Cl, tsl, fzl, sal, sbl, sul = tl
    out, off = [], [0]
    for k, cols in enumerate(_relay_cols(t, dist, tsl, uidl, radius, max(t - max_age, 0), own, rmax)):
        Ck, sak, tk, fk, suk, sbk, uk = Cl[k], sal[k], tsl[k], fzl[k], sul[k], sbl[k], uidl[k]
        for j in cols:
            out.append([float(uk[j]), float(tk[j]), float(fk[j]), float(suk[j])] + Ck[j] + sak[j] + [sbk[j]])
        off.append(len(out))
    M = np.array(out, float) if out else np.empty((0, 5 + 2 * d))
    return M, np.array(off, np.int64)


CASES = [(d, n, K, scale) for d in (2, 3) for n, K in ((1, 5), (5, 5), (3, 9)) for scale in (1.0, 1e-150, 1e150)]


@pytest.mark.parametrize("d,n,K,scale", CASES)
def test_relay_gather_and_listed_tables_equal_the_replaced_code(d, n, K, scale, monkeypatch):
    monkeypatch.setattr(kernels_pass, "use", lambda cells: False)
    monkeypatch.setattr(batch, "SMALL_CELLS", max(batch.SMALL_CELLS, n * K))
    rng = np.random.default_rng([d, n, K, int(np.log10(scale)) + 200, 11])
    sh = _shape(rng, d, "poly")
    packed = 0
    for _it in range(8):
        t = int(rng.integers(2, 12))
        tab, R, Rn = _tables(rng, n, K, d, t, scale, sh)
        # huge ids and steps (beyond 2^53: float64 rounds them, to nearest either way)
        if _it % 4 == 3:
            tab = (tab[0] + 2 ** 60 + 1,) + tab[1:]
        rows = rows_pass(t, R, *tab, sh, DELTA * scale, REACH * scale, AMIN * scale)
        assert rows.small and rows._tl is not None
        fresh = tuple(x.tolist() for x in tab)
        # what the rows pass listed: the tables as they are, and every row's ages
        for i, x in enumerate(rows._tl[:7]):
            assert x is None or x == fresh[i], i
        assert rows._tl[7] == [_ages(t, fresh[2][k], fresh[3][k]) for k in range(n)]
        cs, Nl, ids, ages, keep = rows._tl[8]          # the rows' own fields as lists (N: tuples)
        assert (cs, ids, ages, keep) == (rows.c.tolist(), rows.ids.tolist(), rows.ages.tolist(), rows.keep.tolist())
        assert [list(x) for x in Nl] == rows.N.tolist()
        Rl = Rn.tolist()
        lim = evidence_limit(sh, RADIUS * scale, COMM * scale)
        dt = (tab[0].dtype, rows.ages.dtype)
        want, dist = _evidence_small(t, Rl, fresh, rows, sh, DELTA * scale, lim, dt)
        got, dist2 = _evidence_small(t, Rl, tuple(rows._tl[:7]), rows, sh, DELTA * scale, lim, dt, *rows._tl[7:])
        assert dist == dist2 == [_dists(fresh[1][k], Rl[k]) for k in range(n)]
        for x, y in zip(got, want):
            _same(x, y, "evidence")
        own = rng.integers(0, 50, n).tolist()
        for rmax in (1, 2, 16):
            for o in (own, None):
                a = _relay_small(t, fresh[0], fresh[2], dist, 2.0 * scale, 3, o, rmax, tab)
                b = _relay_small_lists(t, fresh, dist, 2.0 * scale, 3, o, rmax, d)
                for x, y in zip(a, b):
                    _same(x, y, "relay")
                packed += len(a[0])
    assert packed > 0


def test_covers_all_equals_covers_all_reduced():
    """``Store.covers_all`` (Step.after's check) against ``covers(...).all()``, the code it replaces:
    stores whose balls are all everything and not, finite, infinite and NaN references and needs."""
    from setsynth.runtime.knowledge import Store
    rng = np.random.default_rng(11)
    for L, d in ((5, 2), (7, 3)):
        ids = np.arange(1, L + 1)
        store = Store(ids, rng.uniform(-20, 20, (L, d)))
        rows = np.arange(L)
        full_seen = {True: 0, False: 0}
        for it in range(60):
            if it == 30:
                store.materialise(rows, np.zeros((L, d)), np.inf)      # every ball everything
            p = rng.uniform(-30, 30, (L, d))
            if it % 5 == 1:
                p[rng.integers(0, L), rng.integers(0, d)] = rng.choice([np.nan, np.inf, -np.inf])
            need = [float(rng.uniform(0, 50)), np.nan, -np.inf, np.inf, rng.uniform(0, 50, L)][it % 5]
            if it % 7 == 3 and isinstance(need, float) and need == need:
                store.materialise(rows, p if np.isfinite(p).all() else np.zeros((L, d)), need)
            full_seen[store._full] += 1
            for q in (p, p.astype(np.float32), p.tolist()):
                want = bool(store.covers(rows, q, need).all())
                assert store.covers_all(rows, q, need) is want, (it, need)
        assert min(full_seen.values()) > 0, full_seen
