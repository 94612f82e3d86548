"""Issue 9: the follower's slot path and the message made cheaper without changing a bit of any run.

The shortcuts whose equivalence is not obvious, against the formulas they replace, bit for bit, on
random data with the edge cases (zeros of either sign, ties, boundaries) a wrong order of operations
would get wrong. The runs themselves are checked by the run hashes (tests/test_batch.py).
"""
import dataclasses
import inspect
import math

import numpy as np
import pytest

from conftest import assumed_eager
from setsynth.runtime import modes
from setsynth.runtime.agent import Agent
from setsynth.runtime.knowledge import Knowledge, Store
from setsynth.runtime.messages import Assumed, HoldBatch, Message


def _signed_zeros(rng, a, frac=0.15):
    """``a`` with some entries replaced by +0.0 or −0.0."""
    a = np.array(a, float)
    z = rng.random(a.shape) < frac
    a[z] = np.where(rng.random(int(z.sum())) < 0.5, 0.0, -0.0)
    return a


def _hold_eager(AK, S, preds, r, n, d):
    """The assumed trajectory (16) of one message as Agent._assumed_now computes it: the plan's
    positions, then ``z ← AK @ (z − S @ r) + S @ r`` one matrix–vector product per row."""
    out = np.empty((n, d))
    out[:len(preds)] = preds[:, :d]
    z, Sr = preds[-1], S @ r
    for i in range(len(preds), n):
        z = AK @ (z - Sr) + Sr
        out[i] = z[:d]
    return out


@pytest.mark.parametrize("nx,d", [(4, 2), (6, 3), (5, 2)])
def test_hold_batch_same_bits_as_each_message_alone(nx, d):
    """Many messages of one step (plans of several lengths, more or fewer rows than the plan), a
    dense closed loop (every sum's order would show) and a sparse one (the double integrator's):
    every trajectory is the one computed alone, bit for bit, and read-only."""
    rng = np.random.default_rng(nx * 10 + d)
    for dense in (True, False):
        AK = rng.normal(size=(nx, nx)) * 0.6
        if not dense:
            AK[rng.random((nx, nx)) < 0.6] = 0.0
        S = np.vstack([np.eye(d), np.zeros((nx - d, d))])
        if dense:                                       # (any S: the same stack of products)
            S = S + rng.normal(size=S.shape) * 0.3
        hb = HoldBatch(AK, S)
        cases = []
        for t in (0, 1):
            for _ in range(60):
                p = int(rng.integers(1, 8))
                n = max(p, int(rng.choice([1, 3, 12])))
                preds = _signed_zeros(rng, rng.normal(size=(p, nx)) * 10.0 ** rng.integers(-6, 4))
                r = _signed_zeros(rng, rng.normal(size=d) * 10.0 ** rng.integers(-6, 4), 0.3)
                if rng.random() < 0.1:
                    preds[-1, :d], preds[-1, d:] = r, 0.0       # at rest on its reference
                a = Assumed(n, head=lambda k: pytest.fail("computed alone, not by the batch"))
                hb.add(t, a, preds, r)
                cases.append((a, _hold_eager(AK, S, preds, r, n, d)))
        cases[7][0][2:4]                                  # the first read computes its step, at once
        assert all(a._value is not None for a, _ in cases[:60])
        assert all(a._value is None for a, _ in cases[60:])
        for a, want in cases:
            got = a.array
            assert got.tobytes() == want.tobytes() and not got.flags.writeable


def test_hold_batch_of_an_agent_same_bits_as_the_eager_trajectory(team):
    """Through Agent._assumed (the batch of the agent's tube, the step it sends at), mixed with
    messages that do not join a batch (a plan given as a list, no plan): the eager trajectory."""
    a = Agent(min(team.starts), team, np.r_[team.starts[min(team.starts)], np.zeros(2)])
    H, n = a.ASSUMED_HORIZON, team.model.A.shape[0]
    rng = np.random.default_rng(3)
    made = []
    for t in range(3):
        a.t = t
        for k in (0, 1, 2, 4, 5, H, H + 2) * (1 + t):     # fewer than HoldBatch.MIN, or more
            preds = _signed_zeros(rng, rng.normal(size=(k, n)) * 3) if k else []
            r = rng.normal(size=team.model.dim) * 10
            made.append((a._assumed(preds, r), assumed_eager(team, preds, r, H)))
            if k:
                made.append((a._assumed(list(preds), r), assumed_eager(team, preds, r, H)))
    assert a._hold is not None and a._hold[0] is team.tube
    assert sum(lazy._batch is not None for lazy, _ in made) == 6 + 12 + 18       # the plans given as arrays
    for lazy, want in reversed(made):
        assert lazy[1:3].tobytes() == want[1:3].tobytes()
        assert np.asarray(lazy).tobytes() == want.tobytes()
    assert a._hold[1]._pending.keys() == {0}         # step 0: 6 < MIN, left to its messages


def test_hold_batch_leaves_a_small_step_to_its_messages():
    AK, S = np.eye(4) * 0.5, np.vstack([np.eye(2), np.zeros((2, 2))])
    hb = HoldBatch(AK, S)
    preds, r = np.ones((2, 4)), np.zeros(2)
    calls = []
    few = [Assumed(5, head=lambda k: calls.append(k) or _hold_eager(AK, S, preds, r, 5, 2)[:k])
           for _ in range(HoldBatch.MIN - 1)]
    for a in few:
        hb.add(0, a, preds, r)
    assert few[0][1:3].tobytes() == _hold_eager(AK, S, preds, r, 5, 2)[1:3].tobytes()
    assert calls == [3] and few[1]._value is None and few[1]._batch is not None


def test_hold_batch_forgets_steps_never_read():
    """A step not read within KEEP steps is dropped: its trajectories are then computed alone."""
    AK, S = np.eye(4) * 0.5, np.vstack([np.eye(2), np.zeros((2, 2))])
    hb = HoldBatch(AK, S)
    preds, r = np.ones((2, 4)), np.zeros(2)
    old = Assumed(5, head=lambda k: _hold_eager(AK, S, preds, r, 5, 2)[:k])
    hb.add(0, old, preds, r)
    for t in range(1, HoldBatch.KEEP + 2):
        hb.add(t, Assumed(5, head=lambda k: None), preds, r)
    assert 0 not in hb._pending and old._batch is None
    assert old.array.tobytes() == _hold_eager(AK, S, preds, r, 5, 2).tobytes()


# ------------------------------------------------------------------ the message
def test_message_init_is_the_dataclass_init():
    """Message's own __init__ takes the dataclass fields in order with their defaults, sets every
    one, and the instance stays frozen (replace works)."""
    fs = dataclasses.fields(Message)
    params = list(inspect.signature(Message.__init__).parameters.values())[1:]
    assert [p.name for p in params] == [f.name for f in fs]
    for p, f in zip(params, fs):
        if f.default is not dataclasses.MISSING:
            assert p.default == f.default
        elif f.default_factory is not dataclasses.MISSING:
            assert p.default == f.default_factory()
        else:
            assert p.default is inspect.Parameter.empty
    x, r, h = np.zeros(4), np.ones(2), np.array([0.0, 1.0])
    m = Message(3, 5, x, r, "grid", -1, 0, -1, 2, h)
    assert m.__dict__ == {"sender": 3, "t": 5, "x": x, "ref": r, "mode": "grid", "corridor": -1, "chain": 0,
                          "j": -1, "level": 2, "heading": h, "events": (), "assumed": None, "relay": (),
                          "frozen": -1, "side": None}
    vals = dict(sender=4, t=6, x=x, ref=r, mode="platoon", corridor=1, chain=2, j=3, level=0, heading=h,
                events=(("detect", 0),), assumed=np.zeros((1, 2)), relay=((1, r, 2, -1, None),), frozen=9,
                side=(h, 1.0, 7))
    m2 = Message(**vals)
    assert all(getattr(m2, k) is v for k, v in vals.items())
    with pytest.raises(dataclasses.FrozenInstanceError):
        m2.t = 1
    assert dataclasses.replace(m2, t=8).t == 8 and dataclasses.replace(m2, t=8).side is vals["side"]


# ------------------------------------------------------------------ knowledge lookups
def test_remembered_columns_follow_a_growth_and_an_attach():
    """message/reference of UAVs looked up before the table grows and before it moves into a
    team-wide Store (other columns): the latest message and the freshest reference."""
    rng = np.random.default_rng(5)
    ids = list(range(1, 30))
    starts = {u: rng.uniform(-20, 20, 2) for u in ids}
    kn = Knowledge(1, starts)
    want = {}

    def msg(u, t, mine=True):
        m = Message(u, t, np.zeros(4), rng.normal(size=2), "grid", -1, 0, -1, 2, np.array([0.0, 1.0]))
        if mine:
            want[u] = m
        return m
    kn.read([msg(7, 0), msg(3, 0)])
    for u in (7, 3, 9):
        kn.message(u), kn.reference(u)                 # remembered (9: implicit, not remembered)
    kn.read([msg(u, 1) for u in rng.permutation(ids[1:]).tolist()])     # the table grows
    store = Store(ids, np.array([starts[u] for u in ids]))
    other = Knowledge(2, starts)
    other.attach(store, 1)
    other.read([msg(u, 2, False) for u in (29, 28, 27)])      # row 1 takes other columns first
    store.insert(np.zeros(5, int), np.array([20, 21, 22, 23, 24]))     # row 0: columns not in kn's order
    kn.attach(store, 0)
    kn.read([msg(3, 3)])
    for u in ids[1:]:
        assert kn.message(u) is want[u] and np.array_equal(kn.reference(u), want[u].ref)
        c = int(store.pos[0, store.row_of_uid[u]])
        assert kn.message(u) is store.lm[0, c]


# ------------------------------------------------------------------ the helpers, unrolled in 2-D
def _loop_length_bound(a, b):
    s = 0.0
    for ak, bk in zip(a.tolist(), b.tolist()):
        s += abs(bk - ak)
    return s * (1.0 + 1e-9) + 1e-150


def _loop_box_gap(pl, lo, hi):
    s = 0.0
    for pk, lk, hk in zip(pl, lo, hi):
        gk = max(max(lk - pk, pk - hk), 0.0)
        s += gk * gk
    return math.sqrt(s)


def test_unrolled_length_bound_and_box_gap_same_bits():
    from setsynth.runtime.team import _box_gap
    rng = np.random.default_rng(9)
    lo, hi = [-3.0, -0.0], [5.0, 0.0]
    for _ in range(3000):
        a = _signed_zeros(rng, rng.normal(size=2) * 10.0 ** rng.integers(-170, 4), 0.3)
        b = _signed_zeros(rng, a + rng.normal(size=2) * 10.0 ** rng.integers(-170, 4), 0.3)
        if rng.random() < 0.2:
            b[rng.integers(2)] = a[0]
        assert modes._length_bound(a, b) == _loop_length_bound(a, b)
        p = rng.choice([a, b, np.array([rng.choice([-3.0, 5.0, 0.0, -0.0]), a[1]])])
        for box in ((lo, hi), (p.tolist(), p.tolist()), ([-1e300, -1e-300], [1e-300, 1e300])):
            g = _box_gap(p.tolist(), *box)
            assert math.copysign(1.0, g) == 1.0 and g == _loop_box_gap(p.tolist(), *box)
            gap = np.maximum(np.maximum(np.array(box[0]) - p, p - np.array(box[1])), 0.0)
            assert g == np.sqrt(np.add.reduce(gap * gap))           # the array form (obstacles_near)


def test_unrolled_clip_slot_same_bits_on_ties_and_boundaries(team):
    team.clip_slot(np.zeros(2))
    lo, hi = team._slot_last[4], team._slot_last[5]           # the references' box, as floats
    rng = np.random.default_rng(12)
    for _ in range(3000):
        p = _signed_zeros(rng, rng.uniform(np.array(lo) - 5, np.array(hi) + 5), 0.2)
        off = _signed_zeros(rng, rng.normal(size=2) * 3, 0.3)
        if rng.random() < 0.3:                           # the sum exactly on a bound
            k = int(rng.integers(2))
            off[k] = 0.0
            p[k] = rng.choice([lo[k], hi[k]])
        s = [u + v for u, v in zip(p.tolist(), off.tolist())]
        want = np.array([min(max(q, a), b) for q, a, b in zip(s, lo, hi)])
        got = team.clip_slot(p, off)
        assert got.tobytes() == want.tobytes()
        assert got.tobytes() == np.clip(p + off, lo, hi).tobytes() or 0.0 in s


# ------------------------------------------------------------------ the one-lane queue, in Python floats
class _Known:
    def __init__(self, msgs):
        self.msgs = msgs

    def known(self, t, max_age):
        return self.msgs


def _queue_rank_on_arrays(md, x, msgs):
    """queue_target's one-lane rule as written on arrays before (main 5f6489f)."""
    T, d = md.T, md.T.model.dim
    slots, _ = md._queue[md.corridor]
    others = [(uid, m.x[:d]) for uid, m in msgs.items() if m.mode == "approach" and m.corridor == md.corridor]
    xin = T.corridors[md.corridor].entrance[:d]

    def key(P):
        return np.linalg.norm(np.array(P) - xin, axis=1)
    mine = key([x[:d]])[0]
    if others:
        pos = key(np.array([p for _, p in others]))
        ids = np.array([u for u, _ in others])
        rank = int(np.sum((pos < mine) | ((pos == mine) & (ids < md.id))))
    else:
        rank = 0
    rank = min(rank, len(slots) - 1)
    return xin.copy() if rank == 0 else slots[rank].copy()


def test_one_lane_queue_target_same_bits_as_the_array_rule(team):
    """Random queues (other corridors and modes among them, ties in distance: the same point, the
    mirrored one, and by id): the target is the array rule's, bit for bit."""
    c = 0
    xin = team.corridors[c].entrance[:2]
    slots = xin - np.arange(len(team.starts))[:, None] * 0.7 * team.corridors[c].axis[None, :2]
    rng = np.random.default_rng(21)
    ranks = set()
    for trial in range(400):
        me = int(rng.integers(1, 12))
        md = modes.Modes(min(team.starts), team)
        md.id, md.mode, md.corridor = me, "approach", c
        md._queue[c] = (slots, True)
        x = np.r_[xin + rng.normal(size=2) * 10.0 ** rng.integers(-3, 2), rng.normal(size=2)]
        msgs = {}
        for uid in rng.permutation(np.arange(1, 14)).tolist()[: int(rng.integers(0, 9))]:
            if uid == me:
                continue
            e = x[:2] - xin
            p = rng.choice(4)
            q = [xin + rng.normal(size=2) * 5, x[:2].copy(), xin + e[::-1], xin - e][p]
            m = Message(uid, trial, np.r_[q, 0.0, 0.0], q, rng.choice(["approach", "approach", "grid"]),
                        int(rng.choice([c, c, 1])), 0, -1, 2, np.array([0.0, 1.0]))
            msgs[uid] = m
        want = _queue_rank_on_arrays(md, x, msgs)
        got = md.queue_target(x, trial, _Known(msgs))
        assert got.tobytes() == want.tobytes()
        ranks.add(int(np.argmin(np.linalg.norm(slots - got, axis=1))))
    assert len(ranks) >= 4                              # several ranks occur


def test_obstacle_gaps_remembered_only_for_constant_points(team):
    """obstacles_near with the gaps of the last read-only point: the array form's indices for every
    radius; a writable point changed in place (or a view) is not mistaken for the one kept."""
    rng = np.random.default_rng(4)

    def array_form(p, radius):
        gap = np.maximum(np.maximum(team.ob_lo - p, p - team.ob_hi), 0.0)
        return np.flatnonzero(np.sqrt(np.add.reduce(gap * gap, axis=1)) <= radius).tolist()
    lo, hi = team.ob_lo.min(axis=0) - 5, team.ob_hi.max(axis=0) + 5
    for _ in range(200):
        q = rng.uniform(lo, hi)
        q.setflags(write=False)
        w = rng.uniform(lo, hi)
        for radius in rng.uniform(0, 30, 5):
            assert team.obstacles_near(q, radius).tolist() == array_form(q, radius)
            assert team.obstacles_near(w, radius).tolist() == array_form(w, radius)
            w += rng.normal(size=2) * 3                  # changed in place, asked again
            assert team.obstacles_near(w, radius).tolist() == array_form(w, radius)
            v = np.r_[rng.uniform(lo, hi), 0.0][:2]
            v.setflags(write=False)                      # a read-only view of a writable array
            assert team.obstacles_near(v, radius).tolist() == array_form(v, radius)
            v.base[:2] = rng.uniform(lo, hi)
            assert team.obstacles_near(v, radius).tolist() == array_form(v, radius)
