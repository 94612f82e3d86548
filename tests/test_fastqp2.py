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
        assert _qp2_walk(Q, q, Gl, gl, qp.FEAS_TOL) == _qp2_small(Q, q, Gl, gl, qp.FEAS_TOL)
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
