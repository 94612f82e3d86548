"""Issue 9, the agents' own step (fourth round): shortcuts checked bit for bit against the formulas
they replace (the runs themselves: the run hashes, tests/test_batch.py)."""
import numpy as np
import pytest

from setsynth.runtime import modes, separation
from setsynth.runtime.agent import StackedRows, motion_step


class _Rows:
    """The attributes of :class:`~setsynth.runtime.batch.Rows` that StackedRows reads."""

    def __init__(self, rng, L, d):
        cnt = rng.integers(0, 5, size=L)
        cnt[rng.random(L) < 0.2] = 0                       # agents without any row (C)
        self.off = np.concatenate([[0], np.cumsum(cnt)])
        P = int(self.off[-1])
        self.A = np.repeat(np.arange(L), cnt)
        self.ids, self.ages, self.c = rng.integers(1, 99, P), rng.integers(0, 4, P), rng.integers(0, 9, P)
        self.G = rng.normal(size=(P, d))
        self.g = rng.normal(size=P) * 10.0 ** rng.integers(-3, 3, P)
        self.N, self.Q = rng.normal(size=(P, d)), rng.normal(size=P)

    def of(self, k):
        s = slice(int(self.off[k]), int(self.off[k + 1]))
        return self.ids[s], self.ages[s], self.c[s], self.G[s], self.g[s], self.N[s], self.Q[s]


def _one_agent(rows, k, r, delta):
    """What Agent._rows stacks for one agent without side promises (the formula replaced)."""
    _, _, _, Gs, gs, _, _ = rows.of(k)
    Gm, gm = separation.motion_bounds(r, delta)
    return np.concatenate([Gs, Gm]), np.array(gs.tolist() + gm, float)


@pytest.mark.parametrize("d", [2, 3])
def test_stacked_rows_same_bits_as_each_agent_stacking(d):
    rng = np.random.default_rng(40 + d)
    for L in (1, 2, 7, 40):
        rows = _Rows(rng, L, d)
        R = rng.normal(size=(L, d)) * 10.0 ** rng.integers(-3, 4, size=(L, 1))
        R[rng.random((L, d)) < 0.1] = -0.0                 # signed zeros
        delta = float(rng.uniform(0.01, 2.0))
        st = StackedRows(rows, R, delta)
        for k in range(L):
            G, g = _one_agent(rows, k, R[k], delta)
            part = st.of(k)
            ids, a, c, _, _, N, Q = rows.of(k)
            for x, y in zip((part[0], part[1], part[2], part[5], part[6]), (ids, a, c, N, Q)):
                assert x.tobytes() == y.tobytes()
            Gk, gk = part[7]
            assert Gk.shape == G.shape and Gk.tobytes() == G.tobytes()
            assert gk.tobytes() == g.tobytes()
            assert not Gk.flags.writeable and not gk.flags.writeable


def test_motion_step_is_the_motion_rows_half_width():
    rng = np.random.default_rng(3)
    for d in (2, 3):
        for delta in rng.uniform(0.001, 5.0, 50).tolist():
            _, g = separation.motion_bounds(np.zeros(d), delta)
            assert motion_step(delta, d) == g[0]             # 0.0 + s = s


def test_stacked_rows_of_the_reference_mission_same_bits(reference, monkeypatch):
    """The pass's own layout (batch.Rows of a real run, side promises among the agents), stacked
    although the team is small."""
    from setsynth.runtime import agent as agent_mod
    from setsynth.runtime import simulator
    monkeypatch.setattr(agent_mod.StackedRows, "MIN", 1)
    seen = []
    real = agent_mod.StackedRows.__init__

    def init(self, rows, R, delta):
        real(self, rows, R, delta)
        seen.append((self, rows, R.copy(), delta))
    try:
        agent_mod.StackedRows.__init__ = init
        simulator.simulate(reference.scenario, reference, steps=30, batched=True)
    finally:
        agent_mod.StackedRows.__init__ = real
    assert len(seen) == 30
    n = 0
    for st, rows, R, delta in seen:
        for k in range(len(R)):
            G, g = _one_agent(rows, k, R[k], delta)
            Gk, gk = st.of(k)[7]
            assert Gk.tobytes() == G.tobytes() and gk.tobytes() == g.tobytes()
            n += len(rows.of(k)[0])
    assert n > 0                                          # rows (C) among them, not only (M)


# ------------------------------------------------------------------ _far: the band max|e| < dist < Σ|e|
@pytest.mark.parametrize("d", [2, 3])
def test_far_in_the_band_same_answer_as_the_norm(d):
    rng = np.random.default_rng(50 + d)
    rels = [0.0, 1e-16, -1e-16, 2.3e-16, -2.3e-16, 5e-16, -5e-16, 1e-12, -1e-12, 1e-10, -1e-10,
            5e-10, -5e-10, 1e-9, -1e-9, 2e-9, -2e-9, 1e-6, -1e-6]
    for dist in (0.5, 1.0, 3.7, 1e-140, 1e-150, 1e-160, 1e140, 1e150, 1e160):
        for _ in range(300):
            u = np.abs(rng.normal(size=d)) + 0.2              # spread over the axes: inside the band
            u *= rng.choice([-1.0, 1.0], size=d)
            u /= np.linalg.norm(u)
            e = u * dist * (1.0 + rng.choice(rels))
            b = rng.normal(size=d) * dist * 10.0 ** rng.integers(-1, 2)
            a = b + e
            ee = a - b
            with np.errstate(over="ignore"):                  # (dist 1e160: the squares overflow)
                want = bool(np.sqrt(ee @ ee) >= dist)
                assert modes._far(a, b, dist) is want
                assert modes._far_l(a.tolist(), b.tolist(), a, b, dist) is want
    # exactly at the threshold
    for a, b in ([np.array([0.3, 0.4]), np.zeros(2)], [np.array([0.4, -0.3]), np.zeros(2)]):
        ee = a - b
        assert modes._far(a, b, 0.5) is bool(np.sqrt(ee @ ee) >= 0.5)


# ------------------------------------------------------------------ clip_slot_l, slot_offset's cache
def test_clip_slot_l_same_bits_as_np_clip(team):
    lo = team.model.arena_lo + team.shape.support(-np.eye(2))
    hi = team.model.arena_hi - team.shape.support(np.eye(2))
    rng = np.random.default_rng(61)
    for _ in range(500):
        p = rng.uniform(lo - 5, hi + 5)
        off = rng.normal(size=2) * 3
        if rng.random() < 0.1:
            p = np.where(rng.random(2) < 0.5, lo, hi) - off          # sums on the box's faces
        got = np.array(team.clip_slot_l(p.tolist(), off.tolist()))
        assert got.tobytes() == np.clip(p + off, lo, hi).tobytes()
        assert np.array(team.clip_slot_l(p.tolist())).tobytes() == np.clip(p, lo, hi).tobytes()


def test_slot_offset_of_a_heading_changed_in_place_recomputed(team):
    """The offset is kept by the heading object only while it cannot change (read-only, owning its
    data); a writable heading changed in place gets its new offset."""
    from setsynth.formation import right_of
    md = modes.Modes(min(team.starts), team)
    md.lateral, md.pre_lateral, md.pre_rise = 1, -1, 1.0

    def want(h):
        return team.spacing * ((md.lateral - md.pre_lateral) * right_of(h) - md.pre_rise * h)
    h = np.array([0.6, 0.8])
    assert md.slot_offset(h).tobytes() == want(h).tobytes()
    h[:] = [0.8, -0.6]                                   # the same object, other bits
    assert md.slot_offset(h).tobytes() == want(h).tobytes()
    ro = np.array([0.0, 1.0])
    ro.setflags(write=False)
    first = md.slot_offset(ro)
    assert md.slot_offset(ro) is first and first.tobytes() == want(ro).tobytes()
    base = np.array([1.0, 0.0, 0.0, -1.0])
    v = base[2:]                                         # read-only but a view: not kept by identity
    v.setflags(write=False)
    assert md.slot_offset(v).tobytes() == want(v).tobytes()
    base[2:] = [-0.6, 0.8]                               # (its base changed: the view's bits too)
    assert md.slot_offset(v).tobytes() == want(v).tobytes()
    md.lateral = 2                                       # another slot: recomputed for the same heading
    assert md.slot_offset(ro).tobytes() == want(ro).tobytes()


def test_slot_offsets_of_a_shared_heading_each_its_own_slot(team):
    """Followers sharing one read-only heading object (the process-wide memo): each gets the offset
    of its own slot, the same bits as the formula."""
    from setsynth.formation import right_of
    rng = np.random.default_rng(70)
    heads = []
    for _ in range(5):
        h = rng.normal(size=2)
        h /= np.linalg.norm(h)
        h.setflags(write=False)
        heads.append(h)
    mds = [modes.Modes(min(team.starts), team) for _ in range(12)]
    for _ in range(400):
        md = mds[int(rng.integers(len(mds)))]
        md.lateral, md.pre_lateral = int(rng.integers(-3, 4)), int(rng.integers(-3, 4))
        md.pre_rise = float(rng.integers(0, 2))
        h = heads[int(rng.integers(len(heads)))]
        want = team.spacing * ((md.lateral - md.pre_lateral) * right_of(h) - md.pre_rise * h)
        got = md.slot_offset(h)
        assert got.tobytes() == want.tobytes() and not got.flags.writeable
