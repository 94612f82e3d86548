"""The knowledge Store's growth (runtime/knowledge.py, ``Store.capacity`` and ``Store._grow``; issue
9): bounded capacity whatever the order and size of the insertions, the explicit cells kept bit for
bit across growths, and numpy's huge-page switch left as it was found."""
from __future__ import annotations

import numpy as np
import pytest

from setsynth.runtime import knowledge
from setsynth.runtime.knowledge import Store


def _arrays(s: Store) -> dict:
    """Every explicit cell of every row, by (agent row, team row): the values a growth must keep."""
    out = {}
    for a in range(s.n):
        k = int(s.cnt[a])
        for f in Store.FIELDS + ("cu", "col_ids"):
            x = getattr(s, f)[a, :k]
            out[a, f] = list(x) if f == "lm" else x.copy()
    return out


@pytest.mark.parametrize("L, seed", [(300, 0), (300, 1), (64, 2), (1, 3), (2, 4)])
def test_capacity_is_bounded_and_a_growth_keeps_the_cells(L, seed):
    """After every insertion: the widest row fits, ``K <= L`` and ``K <= 4 ×`` the widest row (or
    the first 8), at most one growth lands at or above L / 2 (straight to L); every explicit cell,
    messages included, unchanged by a growth, and the pads hold the implicit values."""
    rng = np.random.default_rng(seed)
    P = rng.uniform(-100, 100, (L, 2))
    s = Store(np.arange(L) * 3 + 1, P)
    upper = 0
    for step in range(25):
        m = int(rng.integers(1, 30 * L + 2))
        a = rng.integers(0, L, m)
        u = rng.integers(0, L, m)
        keep = a != u
        a, u = a[keep], u[keep]
        if len(a):                     # a few cells with content (as a merge leaves them)
            s.insert(a[:1], u[:1])
            c = s.pos[a[0], u[0]]
            s.ts[a[0], c], s.C[a[0], c], s.sa[a[0], c, 1], s.sn[a[0], c] = step, rng.normal(size=2), 0.5, 2
            s.lm[a[0], c] = object()
        before, k0 = _arrays(s), s.K
        s.insert(a, u)
        top = int(s.cnt.max())
        assert top <= s.K <= max(L, 1) and s.K <= max(4 * top, 8), (step, s.K, top)
        if s.K > k0:
            upper += s.K >= L / 2
            assert s.K == L or s.K < L / 2
        after = _arrays(s)
        for key, x in before.items():
            y = after[key][:len(x)]            # (the row's old columns; new ones appended after them)
            assert all(p is q for p, q in zip(x, y)) if key[1] == "lm" else np.array_equal(x, y), key
        pad = np.arange(s.K)[None, :] >= s.cnt[:, None]
        assert (s.C[pad] == knowledge.PAD).all() and (s.ts[pad] == -1).all() and (s.fz[pad] == -1).all()
        assert (s.sa[pad] == 0).all() and (s.sb[pad] == 0).all() and (s.su[pad] == -1).all()
        assert (s.lt[pad] == -1).all() and (s.sn[pad] == 0).all() and (s.cu[pad] == L).all()
        assert (s.col_ids[pad] == -1).all() and all(x is None for x in s.lm[pad])
    assert upper <= 1
    if L >= 64:
        assert s.K == L and upper == 1           # (the tables filled: the growth to L happened)


def test_a_growth_leaves_numpys_huge_page_switch_as_it_was():
    """``_grow`` allocates without numpy's huge-page advice and restores the switch, on or off."""
    was = knowledge._hugepages(True)
    try:
        for on in (True, False):
            knowledge._hugepages(on)
            s = Store(np.arange(600), np.random.default_rng(0).uniform(size=(600, 2)))
            s.reserve(600)                   # (600 × 600 × 8 bytes: above numpy's 4 MiB threshold)
            assert knowledge._hugepages(on) is on
    finally:
        knowledge._hugepages(was)
