"""The message layer after the loop's rewrite (issue 9, docs/method.md §7.8): the same deliveries,
in the same order, with the same fault draws as the network written before it (an oracle here)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from setsynth.runtime.network import SMALL, Network, brute_force_pairs


class _Before:
    """The network as written before: lexsorted pairs, draws in that order, one chunk per delay,
    a three-key lexsort at delivery, messages gathered per distinct sending step."""

    def __init__(self, ids, radius, drop=0.0, delay=0, rng=None):
        self.ids, self.radius, self.drop, self.delay, self.rng = list(ids), radius, drop, delay, rng
        self.pending, self.sent = {}, {}

    def pairs(self, P):
        pr = cKDTree(P).query_pairs(self.radius, output_type="ndarray") if len(P) > 1 else np.zeros((0, 2), int)
        if not len(pr):
            return np.zeros((0, 2), dtype=int)
        both = np.vstack([pr, pr[:, ::-1]])
        return both[np.lexsort((both[:, 1], both[:, 0]))]

    def send(self, t, P, outbox):
        pr = self.pairs(P)
        n = len(pr)
        lost = self.rng.random(n) < self.drop if self.drop > 0 else np.zeros(n, bool)
        lag = self.rng.integers(0, self.delay + 1, n) if self.delay > 0 else np.zeros(n, int)
        pr, lag = pr[~lost], lag[~lost]
        box = np.empty(len(outbox), object)
        for i, o in enumerate(outbox):
            box[i] = o
        self.sent[t] = box
        for k in np.unique(lag).tolist():
            sel = lag == k
            self.pending.setdefault(t + 1 + k, []).append((t, pr[sel, 0], pr[sel, 1]))

    def due(self, t):
        chunks = self.pending.pop(t, [])
        for old in [s for s in self.sent if s < t - 1 - self.delay]:
            del self.sent[old]
        if not chunks:
            z = np.zeros(0, np.int64)
            return z, z, z
        S = np.concatenate([c[1] for c in chunks]).astype(np.int64)
        R = np.concatenate([c[2] for c in chunks]).astype(np.int64)
        TS = np.concatenate([np.full(len(c[1]), c[0], np.int64) for c in chunks])
        o = np.lexsort((TS, S, R))
        return R[o], S[o], TS[o]

    def messages(self, S, TS):
        out = np.empty(len(S), object)
        for ts in np.unique(TS).tolist():
            sel = TS == ts
            out[sel] = self.sent[ts][S[sel]]
        return out


@pytest.mark.parametrize("drop,delay", [(0.0, 0), (0.3, 0), (0.0, 2), (0.25, 3)])
@pytest.mark.parametrize("L", [1, 2, 9, 40])
def test_deliveries_equal_the_network_before(L, drop, delay):
    rng = np.random.default_rng(L * 7 + delay)
    a = Network(list(range(L)), 6.0, drop, delay, np.random.default_rng(11))
    b = _Before(list(range(L)), 6.0, drop, delay, np.random.default_rng(11))
    n = 0
    for t in range(14):
        P = rng.uniform(0, 20, size=(L, 2))
        out = [("m", k, t) for k in range(L)]
        a.send(t, P, out, pairs=a.near_pairs(P) if t % 2 else None)
        b.send(t, P, out)
        Ra, Sa, TSa = a.due(t + 1)
        Rb, Sb, TSb = b.due(t + 1)
        for x, y in ((Ra, Rb), (Sa, Sb), (TSa, TSb)):
            assert x.dtype == np.int64 and np.array_equal(x, y)
        assert a.messages(Sa, TSa).tolist() == b.messages(Sb, TSb).tolist()
        assert a.delivered == len(Ra)
        n += len(Ra)
    assert a.rng.random() == b.rng.random()          # the fault stream drew the same numbers
    if L > 2:
        assert n > 0


def _kd(P, r):
    pr = cKDTree(P).query_pairs(r, output_type="ndarray")
    return {tuple(p) for p in pr.tolist()}


@pytest.mark.parametrize("d", [2, 3])
def test_small_teams_find_the_k_d_trees_pairs(d):
    """Up to SMALL UAVs all pairs are compared with the tree's own test; on the boundary too."""
    rng = np.random.default_rng(d)
    for trial in range(400):
        L = int(rng.integers(2, SMALL + 1))
        if trial % 3 == 0:           # integer lattice: many distances exactly at the radius
            P = rng.integers(0, 6, size=(L, d)).astype(float) * 0.5
            r = float(rng.choice([0.5, 1.0, np.sqrt(2) * 0.5, 1.5, np.sqrt(0.5 ** 2 * 5)]))
        elif trial % 3 == 1:         # one pair at the radius, give or take an ulp
            P = rng.uniform(-3, 3, size=(L, d))
            r = float(np.linalg.norm(P[0] - P[1]))
            r = float(rng.choice([r, np.nextafter(r, 0), np.nextafter(r, 9)]))
        else:
            P = rng.uniform(-1e3, 1e3, size=(L, d))
            r = float(rng.uniform(1, 2e3))
        got = Network(list(range(L)), r).near_pairs(P)
        assert got.shape[1] == 2 and np.all(got[:, 0] < got[:, 1])
        assert {tuple(p) for p in got.tolist()} == _kd(P, r)
    P = rng.uniform(0, 5, size=(SMALL + 1, d))                     # above SMALL: the tree itself
    assert {tuple(p) for p in Network(list(range(SMALL + 1)), 2.0).near_pairs(P).tolist()} == _kd(P, 2.0)


def test_pairs_are_sorted_and_equal_brute_force():
    rng = np.random.default_rng(8)
    for L in (0, 1, 2, 5, 16, 17, 60):
        P = rng.uniform(0, 30, size=(L, 2))
        net = Network(list(range(L)), 7.0)
        got = net.pairs(P)
        assert got.shape == (len(got), 2)
        assert np.array_equal(got, brute_force_pairs(P, 7.0))
