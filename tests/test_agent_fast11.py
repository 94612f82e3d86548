"""Issue 9, the agents' own step (round 11): each shortcut checked bit for bit against the code it
replaces (kept here), on the calls of the reference mission and on random cases that must miss the
cache (the runs themselves: the run hashes, tests/test_batch.py)."""
import numpy as np

from setsynth.runtime import simulate
from setsynth.runtime.agent import Agent
from setsynth.runtime.separation import motion_bounds


def _agent(team):
    uid = min(team.starts)
    return Agent(uid, team, np.r_[team.starts[uid], np.zeros(team.model.A.shape[0] - team.model.dim)])


def _block_before(Gm, sides):
    """``_rows``' (M) and (P) rows as it stacked them before the cache: ``(Gm; −Gp)``."""
    Gp = np.array([p[0] for p in sides], float).reshape(len(sides), -1)
    return np.concatenate([Gm, -Gp])


def _same(a, b):
    assert a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def test_side_block_of_the_reference_mission_same_bits(reference):
    """Every call of the reference mission's first 400 steps against the formula replaced; the cache
    is hit (platoon members renew their promise on the same axis every step)."""
    calls, hits = [], [0]
    real = Agent._side_block

    def rec(self, Gm, sides):
        before = self._sblock
        out = real(self, Gm, sides)
        if before is not None and before[2] is out:
            hits[0] += 1
        calls.append((out, _block_before(Gm, sides)))
        return out
    Agent._side_block = rec
    try:
        simulate(reference.scenario, reference, seed=0, steps=400, batched=True)
    finally:
        Agent._side_block = real
    assert len(calls) > 100 and hits[0] > len(calls) // 2
    for got, want in calls:
        _same(got, want)
        assert not got.flags.writeable


def test_side_block_random_promises_same_bits(team):
    """Random sequences of promises on a few axes (signed zeros among them: other bits, a miss),
    one to three promises, and motion rows of 2-D and 3-D and other (M) rows of 2-D (another array:
    a miss)."""
    rng = np.random.default_rng(111)
    ag = _agent(team)
    axes = [np.array([1.0, 0.0]), np.array([-0.0, 1.0]), np.array([0.0, 1.0]), np.array([0.6, 0.8])]
    axes3 = [np.array([1.0, 0.0, 0.0]), np.array([0.0, -1.0, 0.0])]
    G2, _ = motion_bounds(np.zeros(2), 0.3)
    G3, _ = motion_bounds(np.zeros(3), 0.3)
    G2b = 2.0 * G2                                          # another array of the same shape
    misses = 0
    for _ in range(2000):
        three = rng.random() < 0.2
        pool, Gm = (axes3, G3) if three else (axes, G2 if rng.random() < 0.8 else G2b)
        k = int(rng.integers(1, 4))
        sides = [(pool[int(rng.integers(len(pool)))].copy(), float(rng.normal()), int(rng.integers(9)))
                 for _ in range(k)]
        before = ag._sblock
        got = ag._side_block(Gm, sides)
        misses += before is None or before[2] is not got
        _same(got, _block_before(Gm, sides))
    assert 100 < misses < 2000


def test_rows_with_promises_same_as_before(team):
    """``_rows`` with side promises (the stacked pass's part, as the batched path gives it) against
    the stacking before the cache, promises renewed and expiring from step to step."""
    rng = np.random.default_rng(112)
    ag = _agent(team)
    d = len(ag.r)
    axis = np.array([0.6, 0.8])
    for t in range(200):
        ag.t = t
        if rng.random() < 0.6:
            ag._promise_side(axis if rng.random() < 0.7 else np.array([1.0, 0.0]), float(rng.normal()))
        k = int(rng.integers(0, 4))
        Gs, gs = rng.normal(size=(k, d)), rng.normal(size=k)
        pre = (np.arange(k), np.zeros(k, int), np.arange(k), Gs, gs, np.zeros((k, d)), np.zeros(k))
        (G, g), _ = ag._rows(pre)
        sides = ag.sides
        Gm, gm = motion_bounds(ag.r, team.delta)
        if sides:
            want = np.concatenate([Gs, _block_before(Gm, sides)])
            wg = np.array(gs.tolist() + gm + [-p[1] for p in sides], float)
        else:
            want, wg = np.concatenate([Gs, Gm]), np.array(gs.tolist() + gm, float)
        _same(G, want)
        _same(g, wg)


# ------------------------------------------------------------------ the queue's known messages
def _queue_before(md, x, t, know):
    """``queue_target``'s one-lane 2-D rule as before ``known_pairs``: over ``know.known``'s dict."""
    import math
    T = md.T
    cor = T.corridors[md.corridor]
    slots, straight = md._queue[md.corridor]
    assert straight and T.model.dim == 2
    x0, x1 = cor.entrance[:2].tolist()
    p0, p1 = x[:2].tolist()
    e0, e1 = p0 - x0, p1 - x1
    mine = math.sqrt(e0 * e0 + e1 * e1)
    rank = 0
    for uid, msg in know.known(t, 2 + T.max_delay).items():
        if msg.mode == "approach" and msg.corridor == md.corridor:
            p0, p1 = msg.x[:2].tolist()
            e0, e1 = p0 - x0, p1 - x1
            q = math.sqrt(e0 * e0 + e1 * e1)
            if q < mine or (q == mine and uid < md.id):
                rank += 1
    rank = min(rank, len(slots) - 1)
    return cor.entrance[:2].copy() if rank == 0 else slots[rank].copy()


def test_known_pairs_and_queue_of_the_reference_mission(reference, monkeypatch):
    """Every queue target of the reference mission against the rule over ``known`` (kept above); and
    at each of those calls ``known_pairs`` is ``known``'s pairs (sorted by id: the same list) for
    ages 0 to 40 and later steps (entries too old, never heard of), and so with the Python walk off."""
    from setsynth.runtime import modes
    real = modes.Modes.queue_target
    seen = {"calls": 0, "dropped": 0}

    def rec(self, x, t, know):
        got = real(self, x, t, know)
        assert got.tobytes() == _queue_before(self, x, t, know).tobytes()
        for ma in (0, 1, 2, 5, 40):
            for tt in (t, t + 3, t + 30):
                want = list(know.known(tt, ma).items())
                pairs = modes.known_pairs(know, tt, ma)
                assert sorted(pairs, key=lambda p: p[0]) == want
                assert all(type(u) is int for u, _ in pairs)
                seen["dropped"] += len(want) < int((know.lt >= 0).sum())
        seen["calls"] += 1
        return got
    monkeypatch.setattr(modes.Modes, "queue_target", rec)
    simulate(reference.scenario, reference, seed=0, steps=300, batched=True)
    assert seen["calls"] > 100 and seen["dropped"] > 100
    monkeypatch.setattr(modes, "KNOWN_SMALL", 0)                # every table: through known itself
    seen["calls"] = 0
    simulate(reference.scenario, reference, seed=0, steps=150, batched=True)
    assert seen["calls"] > 10


def test_known_pairs_random_tables():
    """Random tables (never-heard columns, pads, entries of any age, the last column heard, steps
    before the entries) against ``Knowledge.known`` on the same arrays; beyond KNOWN_SMALL columns
    through ``known`` itself."""
    from types import SimpleNamespace

    from setsynth.runtime.knowledge import Knowledge
    from setsynth.runtime.modes import KNOWN_SMALL, known_pairs
    rng = np.random.default_rng(113)
    for _ in range(3000):
        K = int(rng.integers(0, KNOWN_SMALL + 6))
        cols = rng.permutation(100)[:K].astype(np.int64)
        lt = rng.integers(-1, 12, size=K).astype(np.int64)
        lm = np.empty(K, object)
        lm[:] = [object() for _ in range(K)]
        kn = SimpleNamespace(lt=lt, lm=lm, cols=cols)
        kn.known = lambda t, ma, kn=kn: Knowledge.known(kn, t, ma)
        t, ma = int(rng.integers(0, 14)), int(rng.integers(0, 8))
        got = known_pairs(kn, t, ma)
        assert sorted(got, key=lambda p: p[0]) == list(Knowledge.known(kn, t, ma).items())
        assert all(type(u) is int for u, _ in got)
