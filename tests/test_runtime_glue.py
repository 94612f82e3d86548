"""Issue 9, round 3: the agent's own step made cheaper without changing what it computes.

Each shortcut is checked against the formula it replaces, bit for bit, and the sharing that replaced
copies (a reference, a heading, an assumed trajectory) is checked to be safe: the shared arrays are
read-only, so nothing can change them in place.
"""
import numpy as np
import pytest

from conftest import assumed_eager
from setsynth.runtime import modes, separation
from setsynth.runtime.agent import Agent
from setsynth.runtime.messages import Assumed


def test_assumed_on_first_use_same_bits_and_read_only(team):
    rng = np.random.default_rng(0)
    uid = min(team.starts)
    a = Agent(uid, team, np.r_[team.starts[uid], np.zeros(team.model.A.shape[0] - team.model.dim)])
    H = a.ASSUMED_HORIZON
    for k in (0, 1, 3, 4, H, H + 2):
        preds = rng.normal(size=(k, team.model.A.shape[0])) * 3
        r = rng.normal(size=team.model.dim) * 10
        lazy = a._assumed(preds if k else [], r)
        want = assumed_eager(team, preds if k else [], r, H)
        assert isinstance(lazy, Assumed) and len(lazy) == len(want)      # its length without computing it
        a.r = np.zeros(team.model.dim)                                   # the agent moves on: no effect
        np.testing.assert_array_equal(np.asarray(lazy), want)
        assert lazy[1:3].tolist() == want[1:3].tolist()
        assert not lazy.array.flags.writeable
        with pytest.raises(ValueError):
            lazy.array[0, 0] = 1.0


def test_assumed_refuses_a_wrong_length():
    bad = Assumed(3, lambda: np.zeros((2, 2)))
    with pytest.raises(ValueError, match="2 rows, 3 announced"):
        len(bad.array)


def test_references_and_headings_shared_read_only(reference):
    """After a few steps (moves, holds, platoon and DMPC among them in the reference): every agent's
    reference, its record's and its message's are one read-only array, and so is the heading its
    message carries — the copies they replace were needed only if something changed them in place."""
    from setsynth.runtime import simulator
    seen = {}
    real = Agent.step

    def step(self, x, inbox, batch=None):
        u, out = real(self, x, inbox, batch)
        seen[self.id] = (self, out)
        return u, out
    try:
        Agent.step = step
        simulator.simulate(reference.scenario, reference, steps=25)
    finally:
        Agent.step = real
    assert len(seen) >= 5
    for a, out in seen.values():
        assert out.ref is a.r and a.last["ref"] is a.r
        for arr in (a.r, out.ref, out.heading):
            assert not arr.flags.writeable
            with pytest.raises(ValueError):
                arr[0] = 0.0


@pytest.mark.parametrize("d", [2, 3])
def test_motion_rows_same_bits_as_the_array_formula(d):
    rng = np.random.default_rng(d)
    for _ in range(200):
        r = rng.normal(size=d) * 10.0 ** rng.integers(-3, 4)
        delta = float(rng.uniform(0.01, 2.0))
        E, g = separation.motion_rows(r, delta)
        s = delta / np.sqrt(d)
        want = np.concatenate([r + s, -(r - s)])
        assert g.tobytes() == want.tobytes()
        np.testing.assert_array_equal(E, np.vstack([np.eye(d), -np.eye(d)]))


def test_slot_offset_2d_same_bits_as_the_array_formula(team):
    from setsynth.formation import right_of
    rng = np.random.default_rng(5)
    md = modes.Modes(min(team.starts), team)
    for _ in range(300):
        h = rng.normal(size=2)
        h /= np.linalg.norm(h)
        md.lateral, md.pre_lateral = (int(v) for v in rng.integers(-3, 4, size=2))
        md.pre_rise = float(rng.integers(0, 2))         # the predecessor one level up, or in the same level
        want = team.spacing * ((md.lateral - md.pre_lateral) * right_of(h) - md.pre_rise * h)
        got = md.slot_offset(h)
        assert got.tobytes() == want.tobytes() and not got.flags.writeable


def test_norm_shortcut_same_bits_as_linalg_norm():
    rng = np.random.default_rng(9)
    for n in (2, 3, 4, 6):
        for v in rng.normal(size=(200, n)) * 10.0 ** rng.integers(-6, 6, size=(200, 1)):
            assert modes._norm(v) == float(np.linalg.norm(v))
