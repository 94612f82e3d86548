"""The /safety evidence after the loop's rewrite (issue 9): the per-pair choice of the largest
certificate, NaN included, against an entry-by-entry oracle."""
from __future__ import annotations

import numpy as np
import pytest

from setsynth.runtime.safety import SHORT, Evidence, _first_max_per_key, _latest_per_key


def _oracle(key, val):
    """Entry by entry: per key the first largest value; a NaN beats every number (the first NaN)."""
    best = {}
    for e, (k, v) in enumerate(zip(key.tolist(), val.tolist())):
        if k not in best:
            best[k] = e
            continue
        b = val[best[k]]
        if b != b:
            continue
        if v != v or v > b:
            best[k] = e
    return [best[k] for k in sorted(best)]


@pytest.mark.parametrize("kind", ["twice", "many", "negative", "huge"])
def test_first_max_per_key_equals_the_entry_by_entry_choice(kind):
    rng = np.random.default_rng(len(kind))
    for _ in range(300):
        E = int(rng.integers(0, 60)) if rng.random() < 0.7 else int(rng.integers(SHORT, 3 * SHORT))
        if kind == "twice":          # every key at most twice (the simulator's case)
            key = rng.permutation(np.concatenate([np.arange(E // 2), rng.choice(E // 2 + 1, E - E // 2,
                                                                                 replace=False)]))
        elif kind == "many":
            key = rng.integers(0, 6, E)
        elif kind == "negative":
            key = rng.integers(-5, 5, E)
        else:
            key = rng.integers(0, 6, E) + 2 ** 61
        val = np.round(rng.uniform(-1, 2, E), 1)
        val[rng.random(E) < 0.15] = np.nan
        val[rng.random(E) < 0.1] = -np.inf
        got = _first_max_per_key(key, val)
        assert got.tolist() == _oracle(key, val)
        assert np.all(np.diff(key[got]) > 0)


def test_latest_per_key_keeps_the_last_entry():
    rng = np.random.default_rng(1)
    for _ in range(200):
        E = int(rng.integers(0, 50)) if rng.random() < 0.7 else int(rng.integers(SHORT, 3 * SHORT))
        key = rng.integers(0, 10, E) if rng.random() < 0.8 else rng.integers(-4, 4, E)
        v = rng.uniform(size=E)
        k, got = _latest_per_key(key, v)
        want = {}
        for kk, vv in zip(key.tolist(), v.tolist()):
            want[kk] = vv
        assert k.tolist() == sorted(want) and got.tolist() == [want[x] for x in sorted(want)]


def test_a_nan_certificate_is_recorded_not_dropped():
    from setsynth.runtime.separation import Shape
    sh = Shape(np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]]))
    ids = [1, 2, 3]
    starts = {1: np.array([0.0, 0.0]), 2: np.array([3.0, 0.0]), 3: np.array([0.0, 3.0])}
    ev = Evidence(ids, starts, sh, 10.0)
    P = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]])
    recs = [{"action": "governor", "ids": np.array([2, 3]), "bound": np.array([np.nan, 1.5]),
             "ages": np.array([1, 1])},
            {"action": "governor", "ids": np.array([1]), "bound": np.array([2.0]), "ages": np.array([0])},
            {"action": "hold"}]
    ev.step(0, P, recs)
    rows = {(int(r["uav_i"]), int(r["uav_j"])): r for r in ev.table()}
    assert np.isnan(rows[(1, 2)]["bound"]) and rows[(1, 2)]["by"] == 1     # not the valid 2.0 of UAV 2
    assert rows[(1, 3)]["bound"] == 1.5 and rows[(1, 3)]["by"] == 1
    assert not np.all(ev.table()["bound"] >= 0.5)                           # an outside check flags it
