"""Synthesis against a textbook case known by hand, plus the invariance and family laws."""
from pathlib import Path

import numpy as np
import pytest
from ruamel.yaml import YAML

from setsynth import geometry as g
from setsynth.errors import EmptySetError
from setsynth.sets import Polytope, Zonotope
from setsynth.synthesis import controllable_family, lqr_gain, max_rpi, min_rpi

CASE = YAML(typ="safe").load((Path(__file__).parents[1] / "data" / "textbook_integrator.yaml").read_text())


def textbook():
    A, B = np.array(CASE["A"], float), np.array(CASE["B"], float)
    F = lqr_gain(A, B, np.diag(CASE["Q"]), np.diag(CASE["R"]))
    X = Polytope.symmetric_box(CASE["state_box"])
    U = Zonotope.box(CASE["input_box"])
    W = Zonotope.box(CASE["disturbance_box"])
    E = np.vstack([np.eye(2), -np.eye(2)])
    Z = Polytope(np.vstack([X.A, E @ F]), np.r_[X.b, np.tile(CASE["input_box"], 2)])
    return A, B, F, X, U, W, Z


def test_lqr_gain_hand_derived():
    _, _, F, *_ = textbook()
    assert np.allclose(F, CASE["expected"]["F"] * np.eye(2))


def test_max_rpi_hand_derived():
    A, B, F, X, U, W, Z = textbook()
    O, kstar = max_rpi(A + B @ F, Z, W)
    r = CASE["expected"]["T0_radius"]
    assert kstar == 0
    assert g.equal(O, Polytope.symmetric_box([r, r]))


def test_family_hand_derived_radii_and_saturation():
    A, B, F, X, U, W, Z = textbook()
    O, _ = max_rpi(A + B @ F, Z, W)
    fam = controllable_family(O, A, B, U, W, X, entrance=[50.0, 0.0], max_sets=30)   # never covered
    r0, step, jsat = CASE["expected"]["T0_radius"], CASE["expected"]["step"], CASE["expected"]["saturation_index"]
    assert fam.stop_reason == "saturated"
    assert len(fam) == jsat + 2       # T_0..T_10, and T_11 = T_10 which reveals saturation
    for j, T in enumerate(fam.sets):
        rj = min(10.0, r0 + step * j)
        assert g.equal(T, Polytope.symmetric_box([rj, rj])), j


def test_family_stops_when_covered_and_at_max_sets():
    A, B, F, X, U, W, Z = textbook()
    O, _ = max_rpi(A + B @ F, Z, W)
    fam = controllable_family(O, A, B, U, W, X, entrance=[4.0, -4.0], max_sets=30)
    assert fam.stop_reason == "covered" and len(fam) - 1 == 3   # 1.618 + 0.9 j >= 4  at j = 3
    assert fam.index_of([4.0, -4.0]) == 3 and fam.index_of([0.0, 0.0]) == 0 and fam.index_of([11.0, 0]) == -1
    fam = controllable_family(O, A, B, U, W, X, entrance=[50.0, 0.0], max_sets=4)
    assert fam.stop_reason == "max_sets" and len(fam) == 5


def test_max_rpi_is_invariant_by_support_functions():
    A, B, F, X, U, W, Z = textbook()
    AK = np.array([[0.9, 0.3], [-0.2, 0.7]])
    O, _ = max_rpi(AK, Polytope.symmetric_box([1.0, 1.0]), Zonotope.box([0.05, 0.05]))
    V = g.vertices(O)
    succ = np.max(V @ AK.T @ O.A.T, axis=0) + Zonotope.box([0.05, 0.05]).support(O.A)
    assert np.all(succ <= O.b + 1e-9)


def test_max_rpi_empty_when_disturbance_too_large():
    AK = 0.5 * np.eye(2)
    with pytest.raises(EmptySetError):
        max_rpi(AK, Polytope.symmetric_box([1.0, 1.0]), Zonotope.box([1.5, 1.5]))


def test_min_rpi_outer_approximation_with_a_flat_disturbance():
    AK = np.array([[0.5, 0.2], [0.0, 0.4]])
    W = Zonotope([0.0, 0.0], [[0.1], [0.05]])              # flat: one disturbance, two states
    P, info = min_rpi(AK, W, epsilon=1e-2)
    V = g.vertices(P)
    # RPI: A_K P ⊕ W ⊆ P
    assert np.all(np.max(V @ AK.T @ P.A.T, axis=0) + W.support(P.A) <= P.b + 1e-9)
    # contains the minimal RPI set (its 40-term sum), and is within epsilon·Ω of it
    S = Zonotope(np.zeros(2), np.hstack([np.linalg.matrix_power(AK, i) @ W.generators for i in range(40)]))
    assert np.all(S.support(P.A) <= P.b + 1e-9)
    assert np.all(P.b - S.support(P.A) <= 1e-2 * np.abs(P.A).sum(axis=1) + 1e-9)   # Ω ⊆ unit box
    assert info["s"] >= 1
