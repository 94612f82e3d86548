"""Round 2 of issue 9: the two-variable QP's line walk against the full enumeration, bit for bit."""
import numpy as np
import pytest

from setsynth.runtime import qp
from setsynth.runtime.qp import _qp2_small, _qp2_walk


def problems(seed, n=400):
    """Random strictly convex 2-D QPs, some with structure: a box, duplicated rows, a target on the
    box's diagonal (ties), three lines through the optimum, infeasible ones."""
    rng = np.random.default_rng(seed)
    for s in range(n):
        m = int(rng.integers(3, 24))
        M = rng.normal(size=(2, 2))
        Q = 2 * np.eye(2) if s % 2 else M @ M.T + 0.1 * np.eye(2)
        G = rng.normal(size=(m, 2))
        g = G @ rng.normal(size=2) + rng.uniform(0.01, 1.0, size=m)
        q = rng.normal(size=2) * 5
        kind = s % 5
        if kind == 1:                                      # the motion box, the target far on a diagonal
            e = np.vstack([np.eye(2), -np.eye(2)])
            G, g, q = np.vstack([G, e]), np.r_[g + 1.0, np.full(4, 0.3)], np.array([-40.0, -40.0])
        elif kind == 2:                                    # duplicated rows
            G, g = np.vstack([G, G[:3]]), np.r_[g, g[:3]]
        elif kind == 4:                                    # three lines through one vertex (rounded)
            c = rng.uniform(0.1, 1.0, size=2)
            n = rng.normal(size=2)
            n /= np.linalg.norm(n)
            if n @ [1.0, 1.0] < 0:
                n = -n
            G = np.vstack([G, np.eye(2), n])
            g, q = np.r_[g + 2.0, c, n @ c], -4 * (c + 3 * rng.uniform(0.5, 1.0, size=2))
        elif kind == 3:                                    # x_0 <= -1 and x_0 >= 1: infeasible
            G, g = np.vstack([G, [[1.0, 0.0], [-1.0, 0.0]]]), np.r_[g, -1.0, -1.0]
        yield Q, q, G, g


@pytest.mark.parametrize("seed", range(3))
def test_walk_same_bits_as_enumeration(seed):
    qp.COUNTS.clear()
    for Q, q, G, g in problems(seed):
        Gl, gl = G.tolist(), g.tolist()
        want = _qp2_small(Q, q, Gl, gl, qp.FEAS_TOL)
        assert _qp2_walk(Q, q, Gl, gl, qp.FEAS_TOL) == want              # lists
        assert _qp2_walk(Q, q, G, g, qp.FEAS_TOL) == want                # arrays (as qp2 calls it)
    c = qp.COUNTS
    assert c["walk"] > 100 and c["one"] > 20 and c["u0"] > 0 and c["enumeration"] > 0


def test_walk_finds_the_vertex_without_the_enumeration(monkeypatch):
    """The corner of a box: two active rows, found by the walk alone."""
    def refuse(*a):
        raise AssertionError("enumeration called")
    monkeypatch.setattr(qp, "_qp2_small", refuse)
    e = np.vstack([np.eye(2), -np.eye(2)])
    z = qp.qp2(2 * np.eye(2), np.array([-10.0, -6.0]), e, np.full(4, 1.0))
    assert z.tolist() == [1.0, 1.0]


# ------------------------------------------------------------------ per-agent overhead
@pytest.mark.parametrize("floats", [True, False])
def test_obstacles_near_early_out_same_as_every_box(team, monkeypatch, floats):
    """The reference's obstacles, points near and far: the same indices as the formula on every box
    (in Python floats, as for a few obstacles, and on arrays, as for many)."""
    assert 0 < len(team.obstacles) <= 16 and team._ob_boxes is not None
    if not floats:
        monkeypatch.setattr(team, "_ob_boxes", None)
    rng = np.random.default_rng(0)
    lo, hi = team.ob_lo.min(axis=0) - 30, team.ob_hi.max(axis=0) + 30
    seen = set()
    for p in rng.uniform(lo, hi, size=(2000, team.model.dim)):
        for radius in (0.5, team.R, 25.0):
            gap = np.maximum(np.maximum(team.ob_lo - p, p - team.ob_hi), 0.0)
            full = np.flatnonzero(np.linalg.norm(gap, axis=1) <= radius)
            got = team.obstacles_near(p, radius)
            assert got.tolist() == full.tolist()
            seen.add(len(got) > 0)
    assert seen == {True, False}


def test_dmpc_constants_shared_read_only_and_the_same(team):
    """Two agents' solvers share the constant arrays (read-only, Pq aside) and keep their own solver
    state; the arrays equal the constants as computed, layout included; a solve leaves Pq unchanged."""
    from setsynth.runtime.dmpc import _SHARED, _constants
    a, b = team.dmpc(3), team.dmpc(3)
    raw = _constants(team.model, team.tube, 3, 0.1, 1.0)          # as built before: no copy
    assert team.dmpc(2).N == 2 and team.dmpc(2).Pq.shape != a.Pq.shape
    for k in _SHARED:
        va, vb, vf = getattr(a, k), getattr(b, k), raw[k]
        assert va is vb
        for x, y in zip(va if isinstance(va, list) else [va], vf if isinstance(vf, list) else [vf]):
            if isinstance(x, np.ndarray):
                np.testing.assert_array_equal(x, y)
                assert x.flags.c_contiguous == y.flags.c_contiguous and x.strides == y.strides
                assert x.flags.writeable == (k == "Pq")
            else:
                assert x == y
    a.solver = "a's own"
    assert b.solver is None
    Pq = a.Pq.copy()
    d = team.model.dim
    x = np.zeros(team.model.A.shape[0])
    Ga, ga = team.tube.arena_rows()
    e = np.vstack([np.eye(d), -np.eye(d)])
    out = a.solve(x, np.zeros(d), np.ones((3, d)), [(Ga, ga - 1e-6)], (e, np.full(2 * d, 0.5)))
    assert out is not None
    np.testing.assert_array_equal(a.Pq, Pq)


def test_snake_positions_cached_same_bits_as_one_call():
    """A folded queue snake, random points (some repeated): remembered positions equal one batched
    call bit for bit, and each point alone equals its row of the batch."""
    from setsynth.runtime import modes
    rng = np.random.default_rng(3)
    slots = modes._snake(("test", 0), (0.0, 0.0), (1.0, 0.0), (0.0, -1.0), (-30.0, -20.0), (30.0, 20.0),
                         3.0, 60)
    assert not modes.straight_queue(slots, slots[0])
    P = rng.uniform(-30, 30, size=(40, 2))
    P[::7] = P[1]                                            # repeated points
    whole = modes.snake_position(slots, P)
    for i in range(len(P)):
        assert modes.snake_position(slots, P[i:i + 1])[0] == whole[i]
    pts = [p for p in P]
    np.testing.assert_array_equal(modes.snake_positions_cached(slots, pts[:10]), whole[:10])
    np.testing.assert_array_equal(modes.snake_positions_cached(slots, pts), whole)       # part remembered
    np.testing.assert_array_equal(modes.snake_positions_cached(slots, pts[::-1]), whole[::-1])
