"""Geometry engine: hand-derived cases, independent cross-checks, set laws."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.optimize import linprog

from setsynth import geometry as g
from setsynth.errors import EmptySetError, GeometryError, NumericalError
from setsynth.geometry import conversion
from setsynth.sets import Polytope, Zonotope
from setsynth.tolerance import Tolerance


def box(lo, hi):
    return Polytope.box(lo, hi)


# Operations through vertices merge points closer than Tolerance.merge (1e-7), so a result may
# differ from the exact set by that much: set laws are checked at that documented level.
LAW = Tolerance().with_(atol=Tolerance().merge)


def same_set(P, Q, tol=None):
    return g.contains_polytope(P, Q, tol) and g.contains_polytope(Q, P, tol)


# ------------------------------------------------------------------ hand-derived
def test_box_vertices_and_volume():
    P = box([-1, -2, 0], [1, 2, 3])
    V = g.vertices(P)
    assert len(V) == 8
    assert {tuple(v) for v in np.round(V, 9)} == {(x, y, z) for x in (-1, 1) for y in (-2, 2) for z in (0, 3)}
    assert np.isclose(g.volume(P), 2 * 4 * 3)


def test_pontryagin_and_minkowski_of_boxes():
    P = box([-3, -2], [3, 2])
    W = Zonotope.box([1.0, 0.5])
    assert same_set(g.pontryagin_diff(P, W), box([-2, -1.5], [2, 1.5]))
    assert same_set(g.minkowski_sum(P, W), box([-4, -2.5], [4, 2.5]))
    assert same_set(g.minkowski_sum(P, box([0, 0], [1, 1])), box([-3, -2], [4, 3]))


def test_minkowski_sum_of_triangle_and_segment_is_hand_derived():
    T = Polytope.box([0, 0], [1, 1])
    T = Polytope(np.vstack([T.A[[2, 3]], [[1, 1]]]), np.r_[T.b[[2, 3]], 1.0])     # x,y >= 0, x+y <= 1
    S = g.minkowski_sum(T, Zonotope([0.0, 0.0], [[1.0], [0.0]]))                  # ⊕ [-1,1]×{0}
    assert S.n_facets == 4
    assert np.isclose(g.volume(S), 0.5 + 2 * 1)


def test_affine_image_preimage_translate():
    P = box([-1, -1], [1, 1])
    M = np.array([[2.0, 0.0], [0.0, 3.0]])
    assert same_set(g.affine_image(P, M, [1, 0]), box([-1, -3], [3, 3]))
    assert same_set(g.preimage(P, M), box([-0.5, -1 / 3], [0.5, 1 / 3]))
    assert same_set(g.translate(P, [1, 2]), box([0, 1], [2, 3]))
    # singular map: the image of a 3-D box on the plane, through the vertices
    Q = g.affine_image(box([-1, -1, -1], [1, 1, 1]), np.array([[1.0, 0, 0], [0, 1.0, 1.0]]))
    assert same_set(Q, box([-1, -2], [1, 2]))


def test_chebyshev_support_minimal_containment():
    P = box([0, 0], [4, 2])
    c, r = g.chebyshev_center(P)
    assert np.isclose(r, 1.0) and np.isclose(c[1], 1.0)
    assert np.allclose(g.support(P, [[1, 0], [0, -1], [1, 1]]), [4, 0, 6])
    R = g.intersection(P, box([-1, -1], [10, 10]))
    assert R.n_facets == 8 and g.minimal(R).n_facets == 4
    assert g.contains_polytope(box([-1, -1], [5, 5]), P) and not g.contains_polytope(P, box([-1, -1], [5, 5]))
    assert g.is_bounded(P) and not g.is_bounded(Polytope([[1.0, 0.0], [0.0, 1.0]], [1.0, 1.0]))
    assert g.is_empty(g.intersection(box([0, 0], [1, 1]), box([2, 2], [3, 3])))
    assert g.ball_inside(P, [2, 1], 0.99) and not g.ball_inside(P, [2, 1], 1.01)


def test_projection_and_slice():
    P = Polytope(np.array([[1.0, 1.0, 0.0], [-1, 0, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]), [1, 0, 0, 1, 1])
    assert same_set(g.projection(P, [0, 2]), box([0, -1], [1, 1]))
    S = g.slice_(P, [0, 1], [0, 0, 0.5])
    assert np.isclose(g.volume(S), 0.5)


def test_inscribed_ellipsoid_of_rectangle_is_hand_derived():
    E = g.inscribed_ellipsoid(box([-2, -1], [2, 1]))
    assert np.allclose(E.center, 0, atol=1e-5)
    assert np.allclose(E.shape, np.diag([4.0, 1.0]), atol=1e-4)
    assert g.contains_ellipsoid(box([-2, -1], [2, 1]), E)


def test_inscribed_ellipsoid_of_empty_raises():
    with pytest.raises(EmptySetError):
        g.inscribed_ellipsoid(g.intersection(box([0, 0], [1, 1]), box([2, 2], [3, 3])))


def test_empty_and_unbounded_inputs_raise():
    with pytest.raises(EmptySetError):
        g.vertices(g.intersection(box([0, 0], [1, 1]), box([2, 2], [3, 3])))
    half = Polytope([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]], [1.0, 1.0, 1.0])
    with pytest.raises(GeometryError):
        g.vertices(half)
    with pytest.raises(GeometryError, match="dimensions differ"):
        g.intersection(box([0], [1]), box([0, 0], [1, 1]))


# ------------------------------------------------------------------ fallback chain
def test_fallback_chain_records_path(monkeypatch):
    P = box([-1, -1, -1], [1, 1, 1])

    def broken(*a, **k):
        raise conversion.QhullError("forced failure")

    monkeypatch.setattr(conversion, "_hv_qhull", broken)
    V, keep, rec = conversion.vertices_and_facets(P)
    assert rec.method == "cdd-float" and rec.path == "qhull -> cdd-float" and len(V) == 8

    def broken_cdd(P, exact):
        if not exact:
            raise RuntimeError("Numerical inconsistency is found.  Use the GMP exact arithmetic.")
        return orig(P, exact)

    orig = conversion._cdd_hv
    monkeypatch.setattr(conversion, "_cdd_hv", broken_cdd)
    V, keep, rec = conversion.vertices_and_facets(P)
    assert rec.method == "cdd-exact" and rec.path == "qhull -> cdd-float -> cdd-exact"
    assert same_set(g.hull(V)[0], P)


def test_fallback_refuses_a_silently_wrong_float_result(monkeypatch):
    P = box([-1, -1], [1, 1])
    monkeypatch.setattr(conversion, "_hv_qhull", lambda *a: (_ for _ in ()).throw(conversion.QhullError("x")))
    orig = conversion._cdd_hv

    def lossy(P, exact):
        V, keep = orig(P, exact)
        return (V, keep) if exact else (V[:-1], keep)      # drop a vertex, as a faulty float pass would

    monkeypatch.setattr(conversion, "_cdd_hv", lossy)
    V, keep, rec = conversion.vertices_and_facets(P)
    assert rec.method == "cdd-exact" and len(V) == 4


def test_every_method_failing_is_a_numerical_error(monkeypatch):
    monkeypatch.setattr(conversion, "_hv_qhull", lambda *a: (_ for _ in ()).throw(conversion.QhullError("x")))
    monkeypatch.setattr(conversion, "_cdd_hv", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("y")))
    with pytest.raises(NumericalError, match="every method"):
        conversion.vertices_and_facets(box([0, 0], [1, 1]))


# ------------------------------------------------------------------ independent cross-checks
def random_polytope(rng, n, m=None):
    m = m or 3 * n + 4
    A = rng.normal(size=(m, n))
    b = rng.uniform(0.5, 2.0, size=m)
    return Polytope(A, b)


@pytest.mark.parametrize("seed", range(5))
def test_support_h_side_lp_matches_v_side(seed):
    rng = np.random.default_rng(seed)
    P = random_polytope(rng, 3)
    if not g.is_bounded(P):
        pytest.skip("unbounded draw")
    V = g.vertices(P)
    D = rng.normal(size=(30, 3))
    assert np.allclose(g.support(P, D), np.max(D @ V.T, axis=1), atol=1e-7)


@pytest.mark.parametrize("seed", range(5))
def test_minimal_keeps_the_set(seed):
    rng = np.random.default_rng(seed)
    P = g.intersection(random_polytope(rng, 3), box([-1, -1, -1], [1, 1, 1]))
    Pm = g.minimal(P)
    assert Pm.n_facets <= P.n_facets and same_set(P, Pm)
    # every kept row is a facet: dropping it strictly enlarges the set (scipy LP, not our wrapper)
    for i in range(Pm.n_facets):
        rest = np.delete(np.arange(Pm.n_facets), i)
        r = linprog(-Pm.A[i], A_ub=Pm.A[rest], b_ub=Pm.b[rest], bounds=(None, None), method="highs")
        assert r.status == 3 or -r.fun > Pm.b[i] + 1e-9


def test_volume_against_monte_carlo():
    rng = np.random.default_rng(1)
    P = g.intersection(random_polytope(rng, 2, 6), box([-1, -1], [1, 1]))
    X = rng.uniform(-1, 1, size=(200000, 2))
    assert abs(g.volume(P) - 4 * np.mean(P.contains(X))) < 0.03


# ------------------------------------------------------------------ set laws (hypothesis)
coords = st.floats(-3, 3, allow_nan=False)


@st.composite
def polytopes(draw, n=2):
    k = draw(st.integers(n + 1, 7))
    pts = np.array(draw(st.lists(st.lists(coords, min_size=n, max_size=n), min_size=k, max_size=k)))
    pts = np.vstack([pts, pts[0] + np.eye(n) * 0.5])          # never flat
    return g.hull(pts)[0]


@settings(max_examples=25, deadline=None)
@given(polytopes())
def test_law_sum_with_origin(P):
    assert same_set(g.minkowski_sum(P, Zonotope([0.0, 0.0], np.zeros((2, 0)))), P, LAW)


@settings(max_examples=25, deadline=None)
@given(polytopes(), st.floats(0.01, 0.3), st.floats(0.01, 0.3))
def test_law_erosion_then_dilation_inside(P, wx, wy):
    W = Zonotope.box([wx, wy])
    E = g.pontryagin_diff(P, W)
    if not g.is_full_dimensional(E):
        return
    assert g.contains_polytope(P, g.minkowski_sum(g.minimal(E), W), LAW)


@settings(max_examples=25, deadline=None)
@given(polytopes(), st.lists(st.floats(-2, 2), min_size=4, max_size=4))
def test_law_preimage_of_image(P, m):
    M = np.array(m).reshape(2, 2) + 3 * np.eye(2)
    assert same_set(g.preimage(g.affine_image(P, M), M), P, LAW)


@settings(max_examples=25, deadline=None)
@given(polytopes(), st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_law_containment_transitive(P, a, b):
    Q = g.minkowski_sum(P, Zonotope.box([a, a]))
    R = g.minkowski_sum(Q, Zonotope.box([b, b]))
    assert g.contains_polytope(Q, P, LAW) and g.contains_polytope(R, Q, LAW) and g.contains_polytope(R, P, LAW)


@settings(max_examples=15, deadline=None)
@given(polytopes())
def test_law_inscribed_ellipsoid_inside_and_touching(P):
    E = g.inscribed_ellipsoid(P)
    gap = P.b - E.support(P.A)
    assert np.all(gap >= -1e-9)                          # inside
    assert np.min(gap) < 1e-4 * max(1.0, np.abs(P.b).max())   # touches


@pytest.mark.parametrize("pts", [
    [[-6.487, 7.264], [0.829, -4.006], [-1.546, -9.434], [-7.514, 3.412], [2.944, 2.308], [-2.326, 9.944],
     [-5.987, 7.264], [-6.487, 7.764]],
    [[0.478, 9.127], [4.332, 8.242], [8.847, 6.045], [-7.553, -7.511], [2.325, -4.576], [0.978, 9.127],
     [0.478, 9.627]],
])
def test_sums_with_edges_below_the_merge_tolerance_stay_outer(pts):
    """The case Hypothesis found (a dilation by exactly ``merge``): Q = P ⊕ box(1e-7) has corner edges
    2e-7 long, whose vertices the enumeration merged, so Q ⊕ {0} lost a sliver of Q (1.8e-7 beyond
    LAW); such vertices are now enumerated again, merged to rounding only (operations.minkowski_sum)."""
    P = g.hull(np.array(pts))[0]
    Q = g.minkowski_sum(P, Zonotope.box([1e-7, 1e-7]))
    R = g.minkowski_sum(Q, Zonotope.box([0.0, 0.0]))
    assert g.contains_polytope(Q, P, LAW) and g.contains_polytope(R, Q, LAW) and g.contains_polytope(R, P, LAW)
