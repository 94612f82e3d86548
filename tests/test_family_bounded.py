"""The bounded recursion (corridors[].max_facets): held-out rotated corridors.

Every family is checked by the certificates (setsynth.certify, independent of the construction)
and by the sampling oracle of tests/independent.py; the facet budget and the nesting are checked
on the stored arrays.
"""
import independent
import numpy as np
import pytest
from ruamel.yaml import YAML

from setsynth import geometry as g
from setsynth.errors import ScenarioError
from setsynth.pipeline import build
from setsynth.synthesis.family import sweep_normals, sweep_polytope


def rotated_corridor(deg, length, max_facets, max_sets=60, width=2.0):
    """A corridor-only scenario: exit at the origin, entrance `length` m away at `deg` from north."""
    th = np.deg2rad(deg)
    ax = np.array([np.sin(th), np.cos(th)])
    perp = np.array([ax[1], -ax[0]])
    xin = -length * ax
    lo, hi = -length - 1.5, 1.5
    w2 = perp * width / 2
    reg = [lo * ax - w2, lo * ax + w2, hi * ax + w2, hi * ax - w2]
    return {"name": f"rot{deg}", "model": {"kind": "double_integrator", "dim": 2, "Ts": 0.5},
            "constraints": {"input_box": [0.5, 0.5], "velocity_box": [2.0, 2.0],
                            "arena": {"lower": [-45, -45], "upper": [45, 45]}},
            "disturbance": {"Bd": "input", "box": [0.05, 0.05]},
            "terminal": {"kind": "max_rpi", "Q": [1, 1, 1, 1], "R": [10, 10]},
            "corridors": [{"name": "R", "entrance": [float(xin[0]), float(xin[1]), 0.0, 0.0], "exit": [0, 0, 0, 0],
                           "region": [[float(v) for v in p] for p in reg], "max_sets": max_sets,
                           "max_facets": max_facets}]}


def write(tmp_path, doc):
    p = tmp_path / f"{doc['name']}.yaml"
    YAML(typ="safe").dump(doc, p.open("w"))
    return p


def check_stored(path, max_facets):
    fam = independent.load(path, "R")
    sets = fam["sets"]
    assert all(len(h) <= max_facets for _, h in sets)
    # nesting on the stored arrays, by LPs of their own (support of T_{j-1} along the rows of T_j)
    from scipy.optimize import linprog
    for (H0, h0), (H1, h1) in zip(sets, sets[1:]):
        for a, b in zip(H1, h1):
            r = linprog(-a, A_ub=H0, b_ub=h0, bounds=(None, None), method="highs")
            assert -r.fun <= b + 1e-7
    worst = independent.check(fam, k=30)
    assert all(v <= 1e-7 for v in worst.values()), worst


@pytest.mark.parametrize("deg", [15, 30, 60])
def test_rotated_corridor_bounded_family_is_certified(tmp_path, deg):
    p = write(tmp_path, rotated_corridor(deg, 4.0, 60, max_sets=14))
    cf = build(p, tmp_path / "f.h5", progress=None)["R"]
    fam = cf.family
    assert cf.certificate.passed, cf.certificate.details
    assert "swept" in fam.modes                       # the budget is binding: the bounded step ran
    assert all(T.n_facets <= 60 for T in cf.sets)
    r = np.array(fam.volume_ratio)[[m == "swept" for m in fam.modes]]
    assert np.all((r > 0) & (r <= 1 + 1e-9))           # an inner approximation of the exact set
    check_stored(tmp_path / "f.h5", 60)


def test_swept_set_is_the_hull_of_base_and_translate():
    rng = np.random.default_rng(1)
    V = rng.normal(size=(30, 3))
    d = np.array([1.0, 0.5, -0.2])
    d /= np.linalg.norm(d)
    N = sweep_normals(V, d, None)
    for delta in (0.3, 2.0):
        P = sweep_polytope(N, V, d, delta)
        Q, _ = g.hull(np.vstack([V, V + delta * d]))
        assert g.equal(P, Q)


def test_max_facets_below_the_terminal_set_is_a_scenario_error(tmp_path):
    p = write(tmp_path, rotated_corridor(30, 4.0, 12))
    with pytest.raises(ScenarioError, match=r"max_facets"):
        build(p, tmp_path / "f.h5", progress=None)
    assert not (tmp_path / "f.h5").exists()
    doc = rotated_corridor(30, 4.0, 5)
    with pytest.raises(ScenarioError, match=r"corridors\[0\]\.max_facets"):
        build(write(tmp_path, doc), tmp_path / "g.h5", progress=None)


def test_long_rotated_corridor_unclipped_sweep_is_certified(tmp_path):
    # 12 m at 30°: the sweep runs several steps before X_c stops it (the one-LP path of max_sweep)
    p = write(tmp_path, rotated_corridor(30, 12.0, 60, max_sets=8))
    cf = build(p, tmp_path / "f.h5", progress=None)["R"]
    assert cf.certificate.passed, cf.certificate.details
    assert cf.family.modes.count("swept") >= 5 and all(T.n_facets <= 60 for T in cf.sets)
    check_stored(tmp_path / "f.h5", 60)
