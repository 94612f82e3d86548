"""Metrics after the loop's rewrite (issue 9): a blown-up run is never reported safe; the /safety
slack and the formation test give the values computed the plain way."""
from __future__ import annotations

import copy

import numpy as np
import pytest

from setsynth.runtime import simulate
from setsynth.runtime.metrics import compute_metrics, formation_errors, formation_ok, min_pairwise_distance


@pytest.mark.parametrize("L", [5, 32, 40])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_non_finite_position_gives_nan_not_a_distance(L, bad):
    """In the all-pairs branch (L <= 32) a NaN step block used to be skipped by ``min``."""
    rng = np.random.default_rng(L)
    P = rng.uniform(0, 50, size=(30, L, 2))
    assert np.isfinite(min_pairwise_distance(P))
    P[17, 1, 0] = bad
    assert np.isnan(min_pairwise_distance(P))
    assert not (min_pairwise_distance(P) >= 0.5)


@pytest.fixture(scope="module")
def short_run(reference):
    return simulate(reference.scenario, reference, seed=0, steps=40)


def test_a_run_with_a_nan_state_is_not_safe(short_run):
    run = copy.copy(short_run)
    assert compute_metrics(run)["safe"]
    run.state = short_run.state.copy()
    run.state[12, 2, 1] = np.nan                 # a position
    m = compute_metrics(run)
    assert np.isnan(m["min_pairwise_distance"]) and not m["safe"]
    assert np.isnan(m["max_state_violation"]) and np.isnan(m["obstacle_penetration"])
    run.state = short_run.state.copy()
    run.state[12, 2, 3] = np.nan                 # a velocity: the positions are fine
    m = compute_metrics(run)
    assert np.isfinite(m["min_pairwise_distance"]) and np.isnan(m["max_state_violation"]) and not m["safe"]
    run.state, run.input = short_run.state, short_run.input.copy()
    run.input[3, 0, 0] = np.nan
    m = compute_metrics(run)
    assert np.isnan(m["max_input_violation"]) and not m["safe"]


def test_safety_slack_and_formation_equal_the_plain_computation(short_run):
    run, sc = short_run, short_run.scenario
    m = compute_metrics(run)
    ids = sorted(sc.team.start)
    row = {u: k for k, u in enumerate(ids)}
    d, T = sc.model.dim, len(run.state)
    slack = min(float(np.linalg.norm(run.state[t + 1, row[i], :d] - run.state[t + 1, row[j], :d])) - b
                for t, i, j, b in zip(run.safety["t"], run.safety["uav_i"], run.safety["uav_j"],
                                      run.safety["bound"]) if t + 1 < T)
    assert m["safety_bound_slack_min"] == pytest.approx(slack, rel=0, abs=1e-12)
    bad = copy.copy(run)
    bad.safety = run.safety.copy()
    bad.safety["uav_j"][0] = 999                  # an id that is not in the team
    with pytest.raises(KeyError):
        compute_metrics(bad)
    x, lv, pre, lat, hd = run.state[-1], run.level[-1], run.predecessor[-1], run.lateral[-1], run.heading[-1]
    err = formation_errors(x, lv, pre, lat, hd, ids, sc, run.protocol["spacing"])
    for v in (0.2, 1e9):                          # the speed test first or last: the same answer
        want = bool(np.sum(lv == 1) == 1 and np.all(err <= 1.0) and np.all(np.linalg.norm(x[:, d:], axis=1) <= v))
        assert formation_ok(x, lv, pre, lat, hd, ids, sc, run.protocol["spacing"], vmax=v) == want
        assert formation_ok(x, lv, pre, lat, hd, ids, sc, run.protocol["spacing"], vmax=v, err=err) == want


@pytest.mark.parametrize("d", [2, 3])
def test_row_norms_are_numpys_bits(d):
    from setsynth.runtime.separation import rownorm as _norms  # (what metrics uses)
    rng = np.random.default_rng(d)
    D = rng.normal(size=(5000, d)) * 10.0 ** rng.integers(-6, 9, size=(5000, 1))
    assert np.array_equal(_norms(D), np.linalg.norm(D, axis=1))


@pytest.mark.parametrize("ids", [[1, 2, 3, 5, 8], [3, 10 ** 7, 10 ** 9]])   # a table, a binary search
def test_rows_of_ids(ids):
    from setsynth.runtime.metrics import _rows_of
    rng = np.random.default_rng(0)
    u = rng.choice(ids, 50)
    assert _rows_of(ids, u).tolist() == [ids.index(x) for x in u.tolist()]
    assert len(_rows_of(ids, u[:0])) == 0
    for bad in (4, 0, -1, 10 ** 10):
        with pytest.raises(KeyError):
            _rows_of(ids, np.append(u, bad))
