"""The frame construction of docs/method.md §1.1 and the product certificate of §3."""
from pathlib import Path

import independent
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from setsynth.certify import FamilyData, certify_family
from setsynth.errors import ScenarioError
from setsynth.generate import corridor_scenario
from setsynth.geometry import contains_polytope, inscribed_ellipsoid, vertices
from setsynth.geometry.conversion import hull
from setsynth.pipeline import build, family_data
from setsynth.sets import Polytope
from setsynth.synthesis.frame import axis_form, corridor_frame, frame_family, inner_box, reduce_polygon, region_box

DATA = Path(__file__).resolve().parents[1] / "data"
TS = 0.5


def double_integrator(d):
    A1 = np.array([[1.0, TS], [0.0, 1.0]])
    B1 = np.array([[TS ** 2 / 2], [TS]])
    return np.kron(A1, np.eye(d)), np.kron(B1, np.eye(d))


def rot(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


# ------------------------------------------------------------------ pieces
@pytest.mark.parametrize("d", [1, 2, 3])
def test_axis_form_of_double_integrators(d):
    A, B = double_integrator(d)
    form = axis_form(A, B)
    assert form is not None and form.d == d
    assert np.allclose(np.kron(form.A1, np.eye(d)), A) and np.allclose(np.kron(form.B1, np.eye(d)), B)


def test_models_without_axis_form_are_refused():
    A, B = double_integrator(2)
    A2 = A.copy()
    A2[0, 1] = 0.01                                     # couples the x position to the y position
    assert axis_form(A2, B) is None
    B2 = B.copy()
    B2[2, 1] = 0.1
    assert axis_form(A, B2) is None
    assert axis_form(np.eye(3), np.ones((3, 1))) is None


@pytest.mark.parametrize("a", [[1.0, 0.0], [0.3, -2.0], [1.0, 1.0, 0.5], [0.0, 0.0, 3.0], [-1.0, 2.0, -0.2]])
def test_corridor_frame_is_orthogonal_and_points_at_the_entrance(a):
    a = np.array(a)
    Q = corridor_frame(a, np.zeros(len(a)))
    assert np.allclose(Q.T @ Q, np.eye(len(a)), atol=1e-12)
    assert np.allclose(Q[:, 0], a / np.linalg.norm(a))


@pytest.mark.parametrize("theta", [0.0, 0.2, np.pi / 6, np.pi / 4, 2.2])
def test_inner_input_box_lies_in_the_box_and_is_the_known_optimum(theta):
    Q = rot(theta)
    u = np.array([0.5, 0.5])
    h = inner_box(Q, u)
    corners = np.array([[sx, sy] for sx in (-1, 1) for sy in (-1, 1)]) * h
    assert np.all(np.abs(corners @ Q.T) <= u + 1e-15)
    # for a square input box the largest-volume inner square has h = u / (|cos| + |sin|)
    assert np.allclose(h, u / (abs(np.cos(theta)) + abs(np.sin(theta))), rtol=1e-5)


def test_region_box_is_inside_a_rotated_region_and_holds_the_points():
    Q = rot(0.6)
    local = np.array([[-1.5, -1.0], [12.0, -1.0], [12.0, 1.0], [-1.5, 1.2], [5, 1.6]])
    P, _ = hull(local @ Q.T + [3.0, -2.0])
    pts = np.array([[3.0, -2.0], Q @ [10.0, 0.0] + [3.0, -2.0]])
    lo, hi = region_box(Q, pts[0], P, pts)
    corners = np.array([[x, y] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])]) @ Q.T + pts[0]
    assert np.all(P.residual(corners) <= 1e-9)
    S = (pts - pts[0]) @ Q
    assert np.all(S >= lo - 1e-12) and np.all(S <= hi + 1e-12)
    assert hi[0] - lo[0] > 13.0                         # not a timid box: nearly the whole length


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(3, 12), st.floats(0.2, 0.8))
def test_reduce_polygon_keeps_the_inner_set_and_stays_inside(seed, budget, shrink):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(40, 2)) * [3.0, 1.0]
    S, _ = hull(pts)
    c = vertices(S).mean(axis=0)
    inner, _ = hull(c + shrink * (vertices(S) - c))
    R, dropped = reduce_polygon(S, inner, budget)
    VR = vertices(R)
    assert np.all(S.residual(VR) <= 1e-9)                        # R ⊆ S
    assert np.all(R.residual(vertices(inner)) <= 1e-9)           # inner ⊆ R
    assert R.n_facets <= max(budget, S.n_facets - dropped)
    assert dropped == max(0, S.n_facets - R.n_facets)
    if R.n_facets > budget:                                      # only when no vertex could go
        V = vertices(R)
        assert len(ConvexHull(V).vertices) == R.n_facets


# ------------------------------------------------------------------ families
def _write(tmp_path, text, name="c.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_axis_aligned_frame_family_is_the_exact_recursion(tmp_path):
    text = (DATA / "corridor_c1.yaml").read_text().replace("entrance: [-4.3, -21.5, 0, 0]",
                                                            "entrance: [-4.3, -9, 0, 0]")
    frame = build(_write(tmp_path, text), tmp_path / "f.h5", progress=None)["C1"]
    exact = build(_write(tmp_path, text.replace("max_sets: 60", "max_sets: 60\n    synthesis: exact"), "e.yaml"),
                  tmp_path / "e.h5", progress=None)["C1"]
    assert frame.frame is not None and frame.frame.exact_constraints and exact.frame is None
    assert len(frame.sets) == len(exact.sets)
    for Tf, Te in zip(frame.sets, exact.sets):                 # the same sets (Lemma 2)
        assert contains_polytope(Tf, Te) and contains_polytope(Te, Tf)
    assert all(r == 1.0 for r in frame.family.volume_ratio[1:])


@pytest.mark.parametrize("angle", [pytest.param(15, marks=pytest.mark.slow), 30,
                                   pytest.param(45, marks=pytest.mark.slow), 127])
def test_rotated_corridors_are_certified_with_bounded_facets(tmp_path, angle):
    text = corridor_scenario(angle, length=10.0)
    p = _write(tmp_path, text)
    fams = build(p, tmp_path / "r.h5", progress=None, volume_ratios="all")
    cf = fams["R"]
    assert cf.certificate.passed and cf.certificate.method == "product"
    assert cf.family.stop_reason == "covered"
    assert max(T.n_facets for T in cf.sets) <= 64
    r = np.array(cf.family.volume_ratio[1:])
    assert np.all((r > 0.3) & (r <= 1 + 1e-6)), r            # an inner approximation, not a tiny one
    assert not cf.frame.exact_constraints and np.all(r < 1 - 1e-3)   # at an angle, something is lost
    worst = independent.check(independent.load(tmp_path / "r.h5", "R"), k=30)
    assert all(v <= 1e-6 for v in worst.values()), worst
    vertex = certify_family(family_data(fams.scenario, cf.Xc, cf.F, cf.exit, cf.sets, cf.ellipsoids),
                            method="vertices")
    assert vertex.passed


def test_facet_bound_drops_vertices_and_stays_certified(tmp_path):
    text = corridor_scenario(30, length=10.0).replace("max_sets: 80", "max_sets: 80\n    max_facets: 32")
    fams = build(_write(tmp_path, text), tmp_path / "b.h5", progress=None, volume_ratios="all")
    cf = fams["R"]
    assert cf.certificate.passed and cf.family.stop_reason == "covered"
    assert max(T.n_facets for T in cf.sets) == 32 and sum(cf.frame.dropped) > 0     # without the bound: 40
    assert any("dropped=" in p for p in cf.family.paths)
    for a, b in zip(cf.sets, cf.sets[1:]):
        assert contains_polytope(b, a)


def test_a_facet_bound_that_cannot_hold_is_a_one_line_error(tmp_path):
    text = corridor_scenario(30, length=10.0).replace("max_sets: 80", "max_sets: 80\n    max_facets: 8")
    with pytest.raises(ScenarioError, match=r"corridors\[0\]\.max_facets.*T_0 has 16 facets > max_facets = 8"):
        build(_write(tmp_path, text), tmp_path / "x.h5", progress=None)
    assert not (tmp_path / "x.h5").exists()


def test_exact_recursion_stops_at_its_facet_limit(tmp_path):
    text = corridor_scenario(45, length=10.0).replace("max_sets: 80", "max_sets: 80\n    synthesis: exact")
    with pytest.raises(ScenarioError, match=r"max_facets.*exact recursion has \d+ facets > max_facets = 64"):
        build(_write(tmp_path, text), tmp_path / "x.h5", progress=None)


def test_frame_synthesis_needs_a_per_axis_model(tmp_path):
    text = (DATA / "corridor_c1.yaml").read_text()
    text = text.replace("model: {kind: double_integrator, dim: 2, Ts: 0.5}",
                        "model: {kind: linear, dim: 2, Ts: 0.5, A: [[1, 0.01, 0.5, 0], [0, 1, 0, 0.5], "
                        "[0, 0, 1, 0], [0, 0, 0, 1]], B: [[0.125, 0], [0, 0.125], [0.5, 0], [0, 0.5]]}")
    text = text.replace("max_sets: 60", "max_sets: 60\n    synthesis: frame")
    with pytest.raises(ScenarioError, match=r"corridors\[0\]\.synthesis.*per-axis form"):
        build(_write(tmp_path, text), tmp_path / "x.h5", progress=None)


# ------------------------------------------------------------------ the product certificate
def test_product_and_vertex_certificates_agree_on_the_reference(reference):
    sc = reference.scenario
    for cf in reference.corridors.values():
        fd = family_data(sc, cf.Xc, cf.F, cf.exit, cf.sets, cf.ellipsoids)
        a, b = certify_family(fd, method="product"), certify_family(fd, method="vertices")
        assert a.method == "product" and b.method == "vertices" and a.passed and b.passed
        for k in ("rpi", "inside_Xc", "nested", "one_step"):
            assert abs(a.details[k] - b.details[k]) <= 1e-8, k


def _grown(fd, j, by):
    sets = list(fd.sets)
    H, h = sets[j]
    sets[j] = (H, h + by * np.linalg.norm(H, axis=1))
    return FamilyData(**{**fd.__dict__, "sets": sets})


@pytest.mark.parametrize("method", ["product", "vertices"])
def test_both_certificates_catch_a_grown_set(reference, method):
    sc = reference.scenario
    cf = reference.corridors["C1"]
    fd = family_data(sc, cf.Xc, cf.F, cf.exit, cf.sets, cf.ellipsoids)
    j = len(cf.sets) // 2
    bad = certify_family(_grown(fd, j, 0.3), method=method)      # T_j 0.3 m bigger: not one-step controllable
    assert not bad.passed and "one_step" in bad.failures
    bad0 = certify_family(_grown(fd, 0, 0.3), method=method)     # T_0 bigger: no longer RPI
    assert not bad0.rpi


def test_product_certificate_refuses_a_non_product(reference):
    sc = reference.scenario
    cf = reference.corridors["C1"]
    fd = family_data(sc, cf.Xc, cf.F, cf.exit, cf.sets, cf.ellipsoids)
    H, h = fd.sets[3]
    cut = np.array([[1.0, 1.0, 0.3, 0.0]])                      # a row across both axes
    sets = list(fd.sets)
    sets[3] = (np.vstack([H, cut]), np.r_[h, cut[0] @ cf.exit[:4] + 100.0])
    c = certify_family(FamilyData(**{**fd.__dict__, "sets": sets}), method="product")
    assert c.method == "vertices" and not c.passed              # method=product: no product, so no pass
    assert certify_family(FamilyData(**{**fd.__dict__, "sets": sets})).method == "vertices"


def test_three_dimensional_frame_family_is_certified():
    A, B = double_integrator(3)
    ax = np.array([np.cos(0.5) * np.cos(0.15), np.sin(0.5) * np.cos(0.15), np.sin(0.15)])
    Q = corridor_frame(ax, np.zeros(3))
    lo, hi = np.array([-1.5, -1.0, -1.0]), np.array([9.5, 1.0, 1.0])
    corners = np.array(np.meshgrid(*[[lo[k], hi[k]] for k in range(3)])).reshape(3, -1).T @ Q.T
    P, _ = hull(corners)
    ent, ex = np.r_[ax * 8.0, 0, 0, 0], np.zeros(6)
    F, fam, info, fr = frame_family(axis_form(A, B), B, np.full(3, 0.05), np.full(3, 0.5), np.full(3, 2.0), P,
                                    ent, ex, Qw=np.eye(6), Rw=10 * np.eye(3))
    assert fam.stop_reason == "covered" and max(T.n_facets for T in fam.sets) <= 64
    Xc = Polytope(np.vstack([np.hstack([P.A, np.zeros((P.n_facets, 3))]),
                             np.hstack([np.zeros((6, 3)), np.vstack([np.eye(3), -np.eye(3)])])]),
                  np.r_[P.b, np.full(6, 2.0)])
    ells = [inscribed_ellipsoid(T) for T in fam.sets]
    fd = FamilyData(A=A, B=B, Bd=B, d_box=np.full(3, 0.05), u_box=np.full(3, 0.5), Xc=(Xc.A, Xc.b), F=F, exit=ex,
                    sets=[(T.A, T.b) for T in fam.sets], centers=np.array([E.center for E in ells]),
                    shapes=np.array([E.shape for E in ells]))
    cert = certify_family(fd)
    assert cert.method == "product" and cert.passed, cert.details
    assert not certify_family(_grown(fd, len(fam.sets) - 2, 0.3)).passed


@pytest.mark.parametrize("method", ["product", "vertices"])
def test_a_family_built_for_a_smaller_disturbance_is_refused(method):
    A, B = double_integrator(2)
    Q = rot(0.5)
    corners = np.array([[x, y] for x in (-1.5, 9.5) for y in (-1.0, 1.0)]) @ Q.T
    P, _ = hull(corners)
    ent, ex = np.r_[Q[:, 0] * 8.0, 0, 0], np.zeros(4)
    Xc = Polytope(np.vstack([np.hstack([P.A, np.zeros((P.n_facets, 2))]),
                             np.hstack([np.zeros((4, 2)), np.vstack([np.eye(2), -np.eye(2)])])]),
                  np.r_[P.b, np.full(4, 2.0)])

    def data(d_build, d_check):
        F, fam, _, _ = frame_family(axis_form(A, B), B, np.full(2, d_build), np.full(2, 0.5), np.full(2, 2.0), P,
                                    ent, ex, Qw=np.eye(4), Rw=10 * np.eye(2))
        ells = [inscribed_ellipsoid(T) for T in fam.sets]
        return FamilyData(A=A, B=B, Bd=B, d_box=np.full(2, d_check), u_box=np.full(2, 0.5), Xc=(Xc.A, Xc.b), F=F,
                          exit=ex, sets=[(T.A, T.b) for T in fam.sets], centers=np.array([E.center for E in ells]),
                          shapes=np.array([E.shape for E in ells]))

    assert certify_family(data(0.05, 0.05), method=method).passed
    bad = certify_family(data(0.005, 0.05), method=method)
    assert not bad.passed and "one_step" in bad.failures and "rpi" in bad.failures, bad.failures


def test_auto_falls_back_to_the_exact_recursion_when_the_frame_does_not_cover(tmp_path, monkeypatch):
    import setsynth.pipeline as pipeline
    real = pipeline.frame_family

    def short(*args, **kw):                          # a frame family that stops before the entrance
        return real(*args, **{**kw, "max_sets": 3})

    monkeypatch.setattr(pipeline, "frame_family", short)
    text = (DATA / "corridor_c1.yaml").read_text().replace("entrance: [-4.3, -21.5, 0, 0]",
                                                            "entrance: [-4.3, -9, 0, 0]")
    cf = build(_write(tmp_path, text), tmp_path / "a.h5", progress=None)["C1"]
    assert cf.frame is None and cf.family.stop_reason == "covered" and cf.certificate.passed
    assert "frame_fallback" in cf.terminal_info and "max_sets" in cf.terminal_info["frame_fallback"]
    forced = build(_write(tmp_path, text.replace("max_sets: 60", "max_sets: 60\n    synthesis: frame"), "f.yaml"),
                   tmp_path / "f.h5", progress=None)["C1"]
    assert forced.frame is not None and forced.family.stop_reason == "max_sets" and len(forced.sets) == 4
