import numpy as np
import pytest

from setsynth.errors import GeometryError
from setsynth.sets import Ellipsoid, Polytope, Zonotope


def test_rows_are_normalised_and_immutable():
    P = Polytope([[2.0, 0.0], [0.0, -3.0]], [4.0, 3.0])
    assert np.allclose(np.linalg.norm(P.A, axis=1), 1.0)
    assert np.allclose(P.b, [2.0, 1.0])
    with pytest.raises(ValueError):
        P.A[0, 0] = 5.0


def test_zero_rows_dropped_or_make_empty():
    P = Polytope([[0.0, 0.0], [1.0, 0.0]], [1.0, 1.0])
    assert P.n_facets == 1 and not P.trivially_empty
    Q = Polytope([[0.0, 0.0], [1.0, 0.0]], [-1.0, 1.0])
    assert Q.trivially_empty and not Q.contains([0.0, 0.0])


def test_box_contains():
    P = Polytope.box([-1, -2], [1, 2])
    assert P.contains([1.0, 2.0]) and not P.contains([1.1, 0.0])
    assert list(P.contains(np.array([[0, 0], [3, 0]]))) == [True, False]


BAD = [
    (lambda: Polytope([[1.0, 0.0]], [1.0, 2.0]), GeometryError, "b must have length 1"),
    (lambda: Polytope([1.0, 0.0], [1.0]), GeometryError, "A must be 2-D"),
    (lambda: Polytope([[np.nan, 0.0]], [1.0]), GeometryError, "non-finite"),
    (lambda: Polytope([[1.0, 0.0]], [np.inf]), GeometryError, "non-finite"),
    (lambda: Polytope([["a", 0.0]], [1.0]), GeometryError, "numeric"),
    (lambda: Polytope.box([1, 1], [0, 2]), GeometryError, "upper must be >= lower"),
    (lambda: Ellipsoid([0, 0], [[1, 0], [0, -1]]), GeometryError, "positive definite"),
    (lambda: Ellipsoid([0, 0], [[1, 1], [0, 1]]), GeometryError, "symmetric"),
    (lambda: Ellipsoid([0, 0], np.eye(3)), GeometryError, "shape must have 2 rows"),
    (lambda: Zonotope([0, 0], [[1.0, 0.0]]), GeometryError, "generators must have 2 rows"),
    (lambda: Polytope([[1.0, 0.0]], [1.0]).contains([1.0, 2.0, 3.0]), GeometryError, "2 coordinates"),
]


@pytest.mark.parametrize("make, exc, match", BAD)
def test_bad_input(make, exc, match):
    with pytest.raises(exc, match=match):
        make()


def test_zonotope_support_matches_vertices():
    Z = Zonotope([1.0, -1.0], [[1.0, 0.5], [0.0, 2.0]])
    d = np.random.default_rng(0).normal(size=(20, 2))
    assert np.allclose(Z.support(d), np.max(d @ Z.vertices().T, axis=1))


def test_ellipsoid_support_and_contains():
    E = Ellipsoid([1.0, 0.0], np.diag([4.0, 1.0]))
    assert np.isclose(E.support([1.0, 0.0]), 3.0)
    assert E.contains([3.0, 0.0]) and not E.contains([3.01, 0.0])
    assert np.isclose(E.volume(), np.pi * 2.0)
