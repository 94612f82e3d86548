"""The simulator loop's small-team shortcuts (round 11) against the numpy code they replace, kept
here: ``Network.near_pairs`` on Python floats and ``Network.send`` without faults on Python ints."""
import numpy as np
import pytest

from setsynth.runtime import network
from setsynth.runtime.network import SMALL, Network
from setsynth.runtime.separation import rowdot
from setsynth.runtime.simulator import simulate

_TRIU = {n: np.triu_indices(n, 1) for n in range(2, SMALL + 1)}


def _near_numpy(self, P, listed=False):
    """``Network.near_pairs`` as it was (a93accb): numpy's pairs for a small team, else the tree
    (always an array: ``listed`` is ignored)."""
    from scipy.spatial import cKDTree
    L = len(P)
    if L < 2:
        return np.zeros((0, 2), dtype=np.intp)
    if L <= SMALL:
        P = np.asarray(P, float)
        i, j = _TRIU[L]
        D = P[i] - P[j]
        keep = rowdot(D, D) <= self.radius * self.radius
        out = np.empty((np.count_nonzero(keep), 2), np.intp)
        out[:, 0], out[:, 1] = i[keep], j[keep]
        return out
    return cKDTree(P).query_pairs(self.radius, output_type="ndarray")


def _send_numpy(self, t, P, outbox, pairs=None):
    """``Network.send`` as it was (a93accb): keys sorted in numpy, faults drawn when asked for."""
    L = len(self.ids)
    key = self.keys(P, pairs)
    n = len(key)
    keep = ~(self.rng.random(n) < self.drop) if self.drop > 0 else None
    lag = self.rng.integers(0, self.delay + 1, n) if self.delay > 0 else None
    if keep is not None:
        key = key[keep]
        lag = lag[keep] if lag is not None else None
    box = np.empty(len(outbox), object)
    for i, o in enumerate(outbox):
        box[i] = o
    self.sent[t] = box
    groups = [(0, key)] if lag is None else [(k, key[lag == k]) for k in range(self.delay + 1)]
    for k, kk in groups:
        if not len(kk):
            continue
        if keep is None and lag is None:
            r, s = np.divmod(kk, L)
        else:
            r, s = np.divmod(np.sort((kk % L) * L + kk // L), L)
        self.pending.setdefault(t + 1 + k, []).append((t, s, r))


def _positions(rng, L, d, radius):
    """Positions with pairs in range, out of range and at exactly the radius (an axis offset)."""
    P = rng.uniform(0, 2.5 * radius, size=(L, d))
    if L >= 2:
        P[1] = P[0]
        P[1, 0] += radius                      # a pair exactly at the radius
    if L >= 4:
        P[3] = P[2] + np.nextafter(radius, np.inf) * np.eye(d)[d - 1]    # just beyond it
    return P


def _same_queue(a, b):
    assert sorted(a.pending) == sorted(b.pending) and sorted(a.sent) == sorted(b.sent)
    for k in a.pending:
        assert len(a.pending[k]) == len(b.pending[k])
        for (ta, sa, ra), (tb, sb, rb) in zip(a.pending[k], b.pending[k]):
            assert ta == tb and sa.dtype == sb.dtype == np.int64 and ra.dtype == rb.dtype == np.int64
            assert np.array_equal(sa, sb) and np.array_equal(ra, rb)
    for k in a.sent:
        assert a.sent[k].dtype == b.sent[k].dtype == object and len(a.sent[k]) == len(b.sent[k])
        assert all(x is y for x, y in zip(a.sent[k], b.sent[k]))


@pytest.mark.parametrize("d", [2, 3])
def test_near_pairs_small_teams_as_numpy(d):
    rng = np.random.default_rng(11 + d)
    at = beyond = 0
    for L in range(0, SMALL + 3):
        for radius in (1.0, 3.7, 0.3):
            net = Network(range(L), radius)
            for _ in range(20):
                P = _positions(rng, L, d, radius)
                if 3 <= L <= SMALL and rng.random() < 0.2:
                    P[2, 0] = np.nan               # a blown-up run: never in range
                new, old = net.near_pairs(P), _near_numpy(net, P)
                pl = net.near_pairs(P, listed=True)
                if L <= SMALL:
                    assert isinstance(pl, list) and [list(q) for q in pl] == old.tolist()
                else:
                    assert isinstance(pl, np.ndarray) and np.array_equal(pl, old)
                assert new.dtype == old.dtype and new.shape == old.shape and np.array_equal(new, old)
                if 2 <= L <= SMALL and (P[1, 0] - P[0, 0]) ** 2 == radius * radius:
                    assert [0, 1] in new.tolist()          # exactly at the radius: in range
                    at += 1
                if 4 <= L <= SMALL and np.sum((P[3] - P[2]) ** 2) > radius * radius \
                        and np.sum((P[3] - P[2]) ** 2) <= np.nextafter(radius * radius, np.inf) * (1 + 1e-15):
                    assert [2, 3] not in new.tolist()      # one ulp beyond: not
                    beyond += 1
    assert at > 10 and beyond > 10


@pytest.mark.parametrize("drop,delay", [(0.0, 0), (0.0, 2), (0.3, 0), (0.2, 1)])
def test_send_small_queues_as_numpy(drop, delay):
    """The fault-free shortcut and the general path (faults) against the code they replace: the
    same chunks, the same messages, the same fault stream afterwards."""
    rng = np.random.default_rng(7)
    for L in (1, 2, 3, 5, 9, SMALL, SMALL + 1):
        a = Network(range(L), 2.0, drop, delay, np.random.default_rng(3))
        b = Network(range(L), 2.0, drop, delay, np.random.default_rng(3))
        for t in range(30):
            P = _positions(rng, L, 2, 2.0)
            out = [(t, k) if k % 2 else {"id": k} for k in range(L)]
            if t % 3 == 0:
                a.send(t, P, out)
            else:
                a.send(t, P, out, pairs=a.near_pairs(P, listed=t % 3 == 1))
            _send_numpy(b, t, P, out, pairs=None if t % 3 == 0 else _near_numpy(b, P))
            _same_queue(a, b)
            for u in (a, b):
                u.due(t + 1)
            assert np.array_equal(a.rng.random(3), b.rng.random(3))
            _same_queue(a, b)


@pytest.mark.parametrize("L", [5, 12])
def test_evidence_takes_listed_pairs_as_arrays(L):
    """``Evidence.step`` on the pairs as a list (the simulator's, small teams) and as an array: the
    same rows and pair memory (the small path at L = 5, the numpy path at L = 12 > SMALL_TEAM)."""
    from test_batch import _shape

    from setsynth.runtime.safety import SMALL_TEAM, Evidence
    assert (L <= SMALL_TEAM) == (L == 5)
    rng = np.random.default_rng(L)
    ids = [3 * k + 1 for k in range(L)]
    starts = {u: rng.uniform(0, 12, 2) for u in ids}
    a, b = Evidence(ids, starts, _shape(2), 6.0), Evidence(ids, starts, _shape(2), 6.0)
    net = Network(ids, 6.0)
    for t in range(25):
        P = rng.uniform(0, 12, size=(L, 2))
        recs = []
        for k in range(L):
            o = rng.choice([u for u in ids if u != ids[k]], int(rng.integers(0, 4)), replace=False)
            recs.append({"action": "hold" if rng.random() < 0.3 else "dmpc", "ids": list(o),
                         "bound": list(np.round(rng.uniform(0, 3, len(o)), 1)),
                         "ages": list(rng.integers(0, 4, len(o)))})
        pl = net.near_pairs(P, listed=True)
        assert isinstance(pl, list)
        a.step(t, P, recs, pairs=pl)
        b.step(t, P, recs, pairs=np.array(pl, np.intp).reshape(-1, 2))
    ta, tb = a.table(), b.table()
    assert len(ta) and ta.tobytes() == tb.tobytes()
    for f in ("key", "bound", "by", "age"):
        assert np.array_equal(getattr(a, f), getattr(b, f)) and getattr(a, f).dtype == getattr(b, f).dtype


def test_messages_of_several_sending_steps():
    """``Network.messages`` (a few deliveries: Python's min and max) against the sent outboxes."""
    net = Network(range(4), 5.0, 0.0, 2, np.random.default_rng(1))
    for t in range(6):
        net.send(t, np.zeros((4, 2)) + t, [(t, k) for k in range(4)])
    most = 0
    for t in range(1, 7):
        R, S, TS = net.due(t)
        M = net.messages(S, TS)
        assert len(M) == len(S) and [m for m in M] == [(int(ts), int(s)) for s, ts in zip(S, TS)]
        most = max(most, len(set(TS.tolist())))
    assert most > 1                                    # deliveries of several sending steps at once


def _run_equal(a, b):
    for f in ("state", "input", "reference", "mode", "set_index", "level", "chain", "corridor", "action",
              "predecessor", "lateral", "heading"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.dtype == y.dtype and np.array_equal(x, y), f
    assert a.safety.dtype == b.safety.dtype and a.safety.tobytes() == b.safety.tobytes()
    assert a.events == b.events
    assert a.metrics.keys() == b.metrics.keys()
    for k in a.metrics:
        if k.startswith("solve_time"):
            continue                                   # (clock readings)
        assert a.metrics[k] == b.metrics[k] or (a.metrics[k] != a.metrics[k] and b.metrics[k] != b.metrics[k]), k


def _old(monkeypatch):
    monkeypatch.setattr(network.Network, "near_pairs", _near_numpy)
    monkeypatch.setattr(network.Network, "send", _send_numpy)


@pytest.mark.parametrize("batched", [True, False])
def test_reference_run_as_with_the_replaced_code(reference, monkeypatch, batched):
    new = simulate(reference.scenario, reference, seed=0, batched=batched)
    with monkeypatch.context() as m:
        _old(m)
        old = simulate(reference.scenario, reference, seed=0, batched=batched)
    assert new.ok and len(new.safety) and len(new.events)
    _run_equal(new, old)


def test_mixed_run_as_with_the_replaced_code(reference, tmp_path, monkeypatch):
    from conftest import DATA
    from setsynth.family_types import Families
    from setsynth.pipeline import build_type
    from setsynth.scenario import load_scenario
    from setsynth.store import read_families, write_families
    sc = load_scenario(DATA / "mixed.yaml")
    out = tmp_path / "mixed.h5"
    write_families(out, Families(sc, reference.corridors, reference.grid, out, False, {},
                                 {"heavy": build_type(sc, "heavy")}))
    fams = read_families(out, expect_offline_sha=sc.offline_sha256())
    for kw in ({}, {"delay": 1, "drop": 0.1}):
        new = simulate(fams.scenario, fams, steps=200, **kw)
        with monkeypatch.context() as m:
            _old(m)
            old = simulate(fams.scenario, fams, steps=200, **kw)
        assert len(new.safety) and len(new.events)
        _run_equal(new, old)
