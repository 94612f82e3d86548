"""Issue 9, the agents' own step (fifth round): each shortcut checked bit for bit against the formula
it replaces (kept here), on the calls of a recorded mission and on random cases, with the cases that
must invalidate a cache (the runs themselves: the run hashes, tests/test_batch.py)."""
import numpy as np
import pytest

from setsynth.runtime import obstacles as obs
from setsynth.runtime.agent import Agent


def _agent(team):
    uid = min(team.starts)
    return Agent(uid, team, np.r_[team.starts[uid], np.zeros(team.model.A.shape[0] - team.model.dim)])


def _bits(v):
    return np.asarray(v, float).tobytes()


# ------------------------------------------------------------------ the 2-D obstacle row
def _row_numpy(points, normals, shape, r, v):
    """obstacle_row's 2-D candidate choice on numpy arrays and scalars (the formula replaced)."""
    P = np.asarray(points, float)
    W0, off0, M = obs._fixed_candidates(P, normals, shape)
    r = np.asarray(r, float)
    w = np.asarray(v, float)
    room = W0.dot(r) - off0
    best = int(room.argmax())
    vals = M.dot(w)
    k = len(P)
    off = np.maximum.reduce(vals[:k]) + np.maximum.reduce(vals[k:])
    return (w, float(off)) if w.dot(r) - off > room[best] else (W0[best], float(off0[best]))


def _same_row(got, want):
    assert _bits(got[0]) == _bits(want[0])
    assert type(got[1]) is float and np.float64(got[1]).tobytes() == np.float64(want[1]).tobytes()


@pytest.fixture(scope="module")
def row_calls(reference):
    """The obstacle rows of the reference mission (every call the agents make)."""
    from setsynth.runtime import agent as agent_mod
    from setsynth.runtime import simulate
    calls = []
    real = agent_mod.obstacle_row

    def rec(*a):
        calls.append(a)
        return real(*a)
    agent_mod.obstacle_row = rec
    try:
        simulate(reference.scenario, reference, seed=0, steps=300, batched=True)
    finally:
        agent_mod.obstacle_row = real
    assert len(calls) > 100
    return calls


def test_obstacle_row_of_the_reference_mission_same_bits(row_calls):
    picked = set()
    for c in row_calls:
        got, want = obs.obstacle_row(*c), _row_numpy(*c)
        _same_row(got, want)
        picked.add(got[0] is c[4])
    assert picked == {True, False}            # both kinds of candidate won somewhere


def test_obstacle_row_random_same_bits(team):
    """Random references and unit directions round the team's obstacles, near ties between the
    candidates (the closest-point normal equal to a facet normal, rooms equal), signed zeros and
    NaN (numpy's own picks)."""
    rng = np.random.default_rng(44)
    n = 0
    for k, ob in enumerate(team.obstacles):
        nr = team.ob_normals[k]
        c = ob.mean(axis=0)
        for _ in range(400):
            r = c + rng.normal(size=2) * 10.0 ** rng.uniform(-1, 1.5)
            u = rng.random()
            if u < 0.2:                               # a facet normal itself: equal rooms
                w = np.array(nr[rng.integers(len(nr))], float)
            elif u < 0.3:                              # a tube direction (shape.W)
                w = np.array(team.shape.W[rng.integers(len(team.shape.W))], float)
            else:
                w = rng.normal(size=2)
                w /= np.linalg.norm(w)
            if rng.random() < 0.05:
                w[rng.integers(2)] = -0.0 if rng.random() < 0.5 else 0.0
            _same_row(obs.obstacle_row(ob, nr, team.shape, r, w), _row_numpy(ob, nr, team.shape, r, w))
            n += 1
    # the largest support value or the largest room exactly zero (either sign), and NaN
    sq = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    from setsynth.runtime.team import _edge_normals
    nsq = _edge_normals(sq)
    for r in ([0.0, 5.0], [-0.0, 5.0], [5.0, 0.0], [0.0, -0.0], [np.nan, 1.0]):
        for w in ([0.0, 1.0], [-0.0, 1.0], [1.0, 0.0], [1.0, -0.0], [np.nan, 0.0]):
            r_, w_ = np.array(r), np.array(w)
            got, want = obs.obstacle_row(sq, nsq, team.shape, r_, w_), _row_numpy(sq, nsq, team.shape, r_, w_)
            _same_row(got, want)
            n += 1
    # ties of signed zeros (numpy's maximum keeps 0.0 of (−0.0, 0.0), max the first): a point tube at
    # the origin (h_S = ±0) and vertices whose support along w is −0.0 and 0.0
    from setsynth.runtime.separation import Shape
    pt = Shape(np.array([[0.0, 0.0], [-0.0, -0.0], [0.0, -0.0]]))
    tri = np.array([[-0.0, -1.0], [0.0, 1.0], [-2.0, 0.0]])
    zz = np.array([[-0.0, -0.0], [0.0, 0.0], [-2.0, -1.0], [-1.0, -2.0]])    # supports −0.0 and 0.0 along w
    zero_off = 0
    with np.errstate(invalid="ignore", over="ignore"):
        for r in ([3.0, 0.5], [3.0, 4.0], [-0.0, 4.0], [np.inf, 1.0], [-np.inf, 1.0], [1.0, np.inf], [1e308, -1e308]):
            for w in ([1.0, 0.0], [1.0, -0.0], [0.0, 1.0], [0.6, 0.8], [np.inf, 0.0]):
                for ob, sh in ((tri, pt), (zz, pt), (sq, pt), (sq, team.shape), (tri, team.shape)):
                    r_, w_ = np.array(r), np.array(w)
                    nr = _edge_normals(ob)
                    got, want = obs.obstacle_row(ob, nr, sh, r_, w_), _row_numpy(ob, nr, sh, r_, w_)
                    _same_row(got, want)
                    zero_off += got[1] == 0.0 and got[0] is w_
                    n += 1
    assert zero_off > 0                           # the closest-point candidate won with offset ±0
    assert n > 1000


# ------------------------------------------------------------------ the platoon's fallback piece
def test_platoon_fallback_piece_same_as_free_rows(team):
    """The fallback's piece and target against ``free_rows`` and ``exit + 2 axis`` computed afresh;
    a new region object, a new corridor object or another tube gives a new entry."""
    import copy
    a = _agent(team)
    d = team.model.dim
    for cor in team.corridors:
        for _ in range(2):
            (A, g), target = a._fallback(cor)
            A0, b0 = team.tube.free_rows(*cor.region)
            assert _bits(A) == _bits(A0) and _bits(g) == _bits(b0 - 1e-6)
            assert _bits(target) == _bits(cor.exit[:d] + 2.0 * cor.axis)
            assert not g.flags.writeable and not target.flags.writeable
        first = a._fallback(cor)
        assert a._fallback(cor)[0] is first[0]          # kept
        c2 = copy.copy(cor)                             # another corridor object, another region
        c2.region = (np.array(cor.region[0], float), np.array(cor.region[1], float) + 0.5)
        (A2, g2), t2 = a._fallback(c2)
        A0, b0 = team.tube.free_rows(*c2.region)
        assert _bits(g2) == _bits(b0 - 1e-6) and g2.tobytes() != first[0][1].tobytes()
        c2.region = (c2.region[0], c2.region[1] + 0.25)  # the same corridor object, a new region
        (_, g3), _ = a._fallback(c2)
        assert _bits(g3) == _bits(team.tube.free_rows(*c2.region)[1] - 1e-6)


# ------------------------------------------------------------------ a sender's own packed entry
def _own_formula(msgs):
    """messages.own_rows as it was (every message count)."""
    n, d = len(msgs), len(msgs[0].ref)
    M = np.empty((n, 5 + 2 * d))
    M[:, 0] = [m.sender for m in msgs]
    M[:, 1] = [m.t for m in msgs]
    M[:, 2] = [m.frozen for m in msgs]
    M[:, 4:4 + d] = np.array([m.ref for m in msgs], float).reshape(n, d)
    sides = [m.side for m in msgs]
    if all(sd is None for sd in sides):
        M[:, 3], M[:, 4 + d:4 + 2 * d], M[:, -1] = -1, 0.0, 0.0
        return M
    none = np.zeros(d)
    M[:, 3] = [-1 if sd is None else sd[2] for sd in sides]
    M[:, 4 + d:4 + 2 * d] = np.array([none if sd is None else sd[0] for sd in sides], float).reshape(n, d)
    M[:, -1] = [0.0 if sd is None else sd[1] for sd in sides]
    return M


def test_own_row_of_one_message_same_bits(reference):
    """One message's own entry (Message._own, the agent-by-agent merge) against the formula: the
    messages of the reference mission, then random ones (signed zeros, NaN, huge ids and steps,
    numpy integers and floats, 3-D, sides of the wrong length: the formula's error)."""
    from setsynth.runtime import messages, simulate
    from setsynth.runtime.messages import Message, own_rows
    sent = []
    real = messages.Message.__init__

    def rec(self, *a, **k):
        real(self, *a, **k)
        sent.append(self)
    messages.Message.__init__ = rec
    try:
        simulate(reference.scenario, reference, seed=0, steps=200, batched=False)
    finally:
        messages.Message.__init__ = real
    assert len(sent) > 500 and any(m.side is not None for m in sent)
    for m in sent:
        assert _bits(own_rows([m])) == _bits(_own_formula([m]))
    rng = np.random.default_rng(47)
    for _ in range(2000):
        d = int(rng.choice([2, 3]))
        ref = rng.normal(size=d) * 10.0 ** rng.integers(-300, 300)
        if rng.random() < 0.1:
            ref[rng.integers(d)] = rng.choice([-0.0, np.nan, np.inf])
        uid = int(rng.choice([0, 7, 2 ** 53 + 1, 2 ** 62]))
        t = rng.choice([int(rng.integers(0, 10 ** 6)), np.int64(rng.integers(0, 99))])
        fz = int(rng.choice([-1, 5]))
        side = None
        if rng.random() < 0.5:
            ax = rng.normal(size=d)
            ax[rng.random(d) < 0.2] = -0.0
            side = (ax, rng.choice([float(rng.normal()), np.float64(-0.0)]), int(rng.integers(-1, 10 ** 9)))
        m = Message(uid, t, np.zeros(2 * d), ref if rng.random() < 0.8 else ref.tolist(), "grid", -1, 0, -1, 1,
                    np.eye(d)[0], (), None, (), fz, side)
        assert _bits(own_rows([m])) == _bits(_own_formula([m]))
    bad = Message(1, 2, np.zeros(4), np.ones(2), "grid", -1, 0, -1, 1, np.eye(2)[0], (), None, (), -1,
                  (np.ones(3), 0.5, 9))
    with pytest.raises(ValueError):
        _own_formula([bad])
    with pytest.raises(ValueError):
        own_rows([bad])
