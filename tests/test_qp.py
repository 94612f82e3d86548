"""The runtime's exact two-variable QP (setsynth.runtime.qp.qp2) against a cvxpy oracle.

The problems are built so that every branch of the solver is exercised and the optimum is known to
exist: feasible polygons (a known interior point), optima with 0, 1 and 2 active rows (counted on
the oracle's solution), both code paths (plain floats for few rows, numpy for many), and some
infeasible problems.
"""
import numpy as np
import pytest

from setsynth.runtime.qp import SMALL, qp2


def oracle(Q, q, G, g):
    import cvxpy as cp
    u = cp.Variable(2)
    p = cp.Problem(cp.Minimize(0.5 * cp.quad_form(u, cp.psd_wrap(Q)) + q @ u), [G @ u <= g])
    p.solve(solver="CLARABEL")
    return (np.array(u.value), p.value) if p.status == "optimal" else (None, None)


def feasible_problem(rng, rows, scale):
    """A bounded feasible polygon around a random interior point, and a random strictly convex cost."""
    M = rng.normal(size=(2, 2))
    Q = M @ M.T + 0.1 * np.eye(2)
    angles = rng.uniform(0, 2 * np.pi, size=rows)
    G = np.column_stack([np.cos(angles), np.sin(angles)]) * rng.uniform(0.5, 2.0, size=(rows, 1))
    center = rng.normal(size=2)
    g = G @ center + rng.uniform(0.2, 1.5, size=rows)
    q = -Q @ center + rng.normal(size=2) * scale      # unconstrained minimiser: center − Q⁻¹ (scale · normal)
    return Q, q, G, g


def n_active(G, g, u, tol=1e-6):
    return int(np.sum(G @ u >= g - tol * np.maximum(1.0, np.abs(g))))


CASES = [(rows, scale, seed) for rows in (8, 40) for scale in (0.05, 3.0, 30.0) for seed in range(12)]


def test_cases_cover_every_branch():
    """Both code paths, and optima with 0, 1 and 2 active rows, each occur several times."""
    counts = {}
    for rows, scale, seed in CASES:
        Q, q, G, g = feasible_problem(np.random.default_rng([rows, seed, int(scale * 100)]), rows, scale)
        u, _ = oracle(Q, q, G, g)
        k = min(n_active(G, g, u), 2)
        counts[(rows > SMALL, k)] = counts.get((rows > SMALL, k), 0) + 1
    for path in (False, True):
        for k in (0, 1, 2):
            assert counts.get((path, k), 0) >= 3, counts


@pytest.mark.parametrize("rows, scale, seed", CASES)
def test_qp2_matches_oracle_on_feasible_problems(rows, scale, seed):
    Q, q, G, g = feasible_problem(np.random.default_rng([rows, seed, int(scale * 100)]), rows, scale)
    u, val = oracle(Q, q, G, g)
    mine = qp2(Q, q, G, g)
    assert mine is not None, "a feasible problem reported infeasible"
    assert np.all(G @ mine <= g + 1e-8 * np.maximum(1.0, np.abs(g)))
    cost = 0.5 * mine @ Q @ mine + q @ mine
    assert abs(cost - val) <= 1e-6 * max(1.0, abs(val))
    assert np.allclose(mine, u, atol=1e-4)           # strictly convex: the minimiser is unique


@pytest.mark.parametrize("rows", [8, 40])
@pytest.mark.parametrize("seed", range(4))
def test_qp2_reports_infeasible(rows, seed):
    rng = np.random.default_rng([seed, rows, 7])
    Q, q, G, g = feasible_problem(rng, rows, 1.0)
    d = rng.normal(size=2)
    d /= np.linalg.norm(d)
    # two opposite half-planes d·u <= -1 and -d·u <= -1 leave nothing
    G = np.vstack([G, d, -d])
    g = np.r_[g, -1.0, -1.0]
    assert oracle(Q, q, G, g)[0] is None
    assert qp2(Q, q, G, g) is None


def test_qp2_with_box_pruning_matches_without():
    """``box=`` drops rows that hold on the whole box: the solution is that of the full problem."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        Q, q, G, g = feasible_problem(rng, 30, 5.0)
        box = np.array([3.0, 3.0])
        e = np.eye(2)
        full = qp2(Q, q, np.vstack([G, e, -e]), np.r_[g, box, box])
        pruned = qp2(Q, q, G, g, box=box)
        assert full is not None and pruned is not None and np.allclose(full, pruned, atol=1e-9)
