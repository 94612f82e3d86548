"""The two-variable QP on badly scaled rows (issue 9, round 3): its zero and parallel thresholds are
relative to the rows' norms, so multiplying a row and its bound by a positive number changes nothing.

Scaling by a power of two is exact in floating point (every product, quotient and sum of the solver
scales by a power of two as well, without rounding anew), so the scaled problem must give the
unscaled problem's answer *bit for bit* — on every path: the unconstrained minimiser, one active
row, the line walk, the full enumeration and the vectorised form for many rows. With thresholds
absolute in the rows' units (before), a row of norm 1e-8 had no one-row candidate (``rᵀQ⁻¹r`` below
1e-15): the answer was feasible but costlier. The feasibility tolerance is 0 here: it is an
absolute slack on the bound (:data:`~setsynth.runtime.qp.FEAS_TOL`, the governor's rows are unit
rows), not one of the thresholds.
"""
import numpy as np
import pytest

from setsynth.runtime import qp
from setsynth.runtime.qp import _qp2_small, _qp2_walk


def problems(seed, n=300):
    """Random strictly convex 2-D QPs with a nonempty feasible set, bounds of size at most 1 (a
    quarter of them with a duplicated row, a quarter with three lines through one point)."""
    rng = np.random.default_rng(seed)
    for s in range(n):
        m = int(rng.integers(3, 20))
        M = rng.normal(size=(2, 2))
        Q = 2 * np.eye(2) if s % 2 else M @ M.T + 0.1 * np.eye(2)
        G = rng.normal(size=(m, 2))
        G /= np.linalg.norm(G, axis=1)[:, None]
        c = rng.uniform(-0.3, 0.3, size=2)
        g = G @ c + rng.uniform(0.01, 0.5, size=m)
        q = rng.normal(size=2) * 5
        if s % 4 == 1:
            G, g = np.vstack([G, G[:2]]), np.r_[g, g[:2]]
        elif s % 4 == 3:                                   # a corner with a third row through it
            n3 = G[0] + G[1]
            G, g = np.vstack([G, n3]), np.r_[g, g[0] + g[1]]
        yield Q, q, G, g


def scaled(rng, G, g, lo=-60, hi=20):
    """Each row and its bound times its own power of two, 2^lo … 2^hi (some rows of norm ~1e-18)."""
    s = np.ldexp(1.0, rng.integers(lo, hi, size=len(g)))
    return G * s[:, None], g * s


@pytest.mark.parametrize("seed", range(2))
def test_power_of_two_row_scaling_gives_the_same_bits(seed):
    rng = np.random.default_rng(100 + seed)
    qp.COUNTS.clear()
    solved = tiny = 0
    for Q, q, G, g in problems(seed):
        want = _qp2_small(Q, q, G.tolist(), g.tolist(), 0.0)
        assert _qp2_walk(Q, q, G, g, 0.0) == want                      # the walk, unscaled
        Gs, gs = scaled(rng, G, g)
        assert _qp2_small(Q, q, Gs.tolist(), gs.tolist(), 0.0) == want  # the enumeration, scaled
        assert _qp2_walk(Q, q, Gs, gs, 0.0) == want                    # the walk, scaled
        solved += want is not None
        tiny += bool(np.min(np.abs(Gs)) < 1e-8)
    c = qp.COUNTS
    assert solved > 200 and tiny > 200
    assert c["walk"] > 50 and c["one"] > 50 and c["u0"] > 0


def test_vectorised_form_scale_free():
    """More rows than :data:`~setsynth.runtime.qp.SMALL`: the numpy enumeration, the same property."""
    rng = np.random.default_rng(7)
    seen = 0
    for Q, q, G, g in problems(3, n=60):
        reps = -(-(qp.SMALL + 1) // len(g))
        G, g = np.tile(G, (reps, 1)), np.tile(g, reps)              # duplicated rows: ties
        assert len(g) > qp.SMALL
        want = qp.qp2(Q, q, G, g, tol=0.0)
        Gs, gs = scaled(rng, G, g)
        got = qp.qp2(Q, q, Gs, gs, tol=0.0)
        assert (got is None) == (want is None)
        if want is not None:
            assert got.tolist() == want.tolist()
            seen += 1
    assert seen > 40


def test_tiny_row_alone_active_is_met_on_its_line():
    """min ‖u − (2, 0)‖² s.t. 1e-9·u_0 <= 1e-9: the optimum (1, 0), on the tiny row's line (with the
    absolute threshold: no candidate for the row, and no vertex at all — None). Tolerance 0: the
    default slack, 1e-9 on the bound, would accept the unconstrained minimiser for the tiny rows."""
    for k in (0, -30, -60):
        s = float(np.ldexp(1.0, k))
        z = qp.qp2(2 * np.eye(2), np.array([-4.0, 0.0]), np.array([[s, 0.0]]), np.array([s]), tol=0.0)
        assert z is not None and z.tolist() == [1.0, 0.0]
