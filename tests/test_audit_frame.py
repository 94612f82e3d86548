"""Audit of the frame construction (docs/method.md §1.1) and the product certificate (§3).

Each test of the first part reproduces a defect the audit found (they were strict xfails until
fixed: the region box without room at the exit, an unchecked solver box, the frame's empty T_0
without a fallback, an entrance velocity outside the frame's box, an entrance at the exit, a wrong
facet-limit message, cddlib float losing vertices silently, the product certificate's absolute
thresholds far from the origin). The second part: properties that were checked and hold, in cases
the other test files do not cover.
"""

import independent
import numpy as np
import pytest

from setsynth.certify import FamilyData, certify_family
from setsynth.certify.checks import cdd_vertices, vertex_completeness
from setsynth.certify.product import _interval_completeness, factor_subspaces
from setsynth.errors import ScenarioError, SetsynthError
from setsynth.generate import corridor_scenario
from setsynth.geometry import intersection
from setsynth.pipeline import build, region_polytope
from setsynth.scenario import load_scenario
from setsynth.sets import Polytope
from setsynth.synthesis.frame import axis_form, corridor_frame, frame_family, region_box


def _vec(v):
    return "[" + ", ".join(f"{float(x):.10g}" for x in v) + "]"


def scenario(region, entrance, exit_, *, Ts=0.5, ubox=(0.5, 0.5), vbox=(2.0, 2.0), dbox=(0.05, 0.05), Bd="input",
             Q=(1, 1, 1, 1), R=(10, 10), max_sets=80, synthesis=None):
    """A one-corridor 2-D scenario text (the reference's model unless told otherwise)."""
    region = np.asarray(region, float)
    lo, hi = np.floor(region.min(0) - 5), np.ceil(region.max(0) + 5)
    bd = "input" if isinstance(Bd, str) else "[" + ", ".join(_vec(r) for r in np.asarray(Bd)) + "]"
    text = (f"name: audit\nmodel: {{kind: double_integrator, dim: 2, Ts: {Ts}}}\n"
            f"constraints:\n  input_box: {_vec(ubox)}\n  velocity_box: {_vec(vbox)}\n"
            f"  arena: {{lower: {_vec(lo)}, upper: {_vec(hi)}}}\n"
            f"disturbance: {{Bd: {bd}, box: {_vec(dbox)}}}\n"
            f"terminal: {{kind: max_rpi, Q: {_vec(Q)}, R: {_vec(R)}}}\n"
            f"corridors:\n  - name: R\n    entrance: {_vec(entrance)}\n    exit: {_vec(exit_)}\n"
            f"    region: [{', '.join(_vec(p) for p in region)}]\n    max_sets: {max_sets}\n")
    return text + (f"    synthesis: {synthesis}\n" if synthesis else "")


def _load(tmp_path, text, name="s.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _frame_of(sc, max_sets=None):
    """frame_family exactly as pipeline.build_corridor calls it (no ellipsoids, no certificates)."""
    cor = sc.corridors[0]
    m, c = sc.model, sc.constraints
    arena = Polytope.box(c.arena_lower, c.arena_upper)
    return frame_family(axis_form(m.A, m.B), sc.disturbance.Bd, sc.disturbance.box, c.input_box, c.velocity_box,
                        intersection(region_polytope(cor.region), arena), cor.entrance, cor.exit,
                        Qw=sc.terminal.Q, Rw=sc.terminal.R, terminal_kind=sc.terminal.kind,
                        max_sets=cor.max_sets if max_sets is None else max_sets)


def _fd(path, corridor="R"):
    fam = independent.load(path, corridor)
    return fam, FamilyData(A=fam["A"], B=fam["B"], Bd=fam["Bd"], d_box=independent.box_half(fam["D"]),
                           u_box=independent.box_half(fam["U"]), Xc=fam["Xc"], F=fam["F"], exit=fam["exit"],
                           sets=fam["sets"], centers=fam["centers"], shapes=fam["shapes"])


ROT30 = [[-1.8, 0.1], [-0.8, -1.6], [20.4, 10.6], [19.4, 12.4]]      # C1's length at 30 degrees
PENTAGON = [[0, 0], [15, 5], [17, 9], [10, 12], [1, 4]]


# ------------------------------------------------------------------ defects

def test_a_corridor_whose_exit_has_room_in_the_region_builds(tmp_path):
    # The exit (2, 2.5) is >= 1.33 m from every wall of the pentagon: the exact terminal set of the
    # true constraints exists (pipeline._terminal_exact: 22 facets, k* = 5). The frame's region box
    # has lo[0] = -5e-8, i.e. the exit on its back face, so no RPI set fits in X_k.
    sc = load_scenario(_load(tmp_path, scenario(PENTAGON, [13, 8, 0, 0], [2, 2.5, 0, 0])))
    F, fam, info, frame = _frame_of(sc, max_sets=2)
    assert fam.sets[0].contains(sc.corridors[0].exit)


def test_the_pentagon_exit_has_a_true_terminal_set(tmp_path):
    """The scenario of the test above is feasible: its exact terminal set is a proper polytope."""
    from setsynth.pipeline import _terminal_exact, disturbance_set, lift_positions, state_box
    sc = load_scenario(_load(tmp_path, scenario(PENTAGON, [13, 8, 0, 0], [2, 2.5, 0, 0])))
    cor = sc.corridors[0]
    Xc = intersection(state_box(sc), lift_positions(region_polytope(cor.region), 4))
    _, O, _ = _terminal_exact(sc, cor, Xc, disturbance_set(sc), None)
    assert O.n_facets >= 4 and O.contains(np.zeros(4))



def test_a_region_box_failure_names_the_region(tmp_path):
    # the tip of a triangle as the entrance: no frame-aligned box holds it with room at the exit
    text = scenario([[-3, -3], [-3, 3], [18, 0]], [18, 0, 0, 0], [0, 0, 0, 0], synthesis="frame")
    with pytest.raises(ScenarioError) as err:
        build(_load(tmp_path, text), tmp_path / "f.h5", progress=None)
    assert err.value.key == "corridors[0].region" and "synthesis: exact" in str(err.value)
    assert not (tmp_path / "f.h5").exists()


def test_region_box_holds_the_entrance_or_raises(tmp_path):
    # A triangle whose tip is the entrance: no box of positive width holds it. Through the CLI the
    # build exits 0 with 'stop saturated' and the entrance 15 m outside T_N (measured), because
    # Clarabel fails, SCS returns 'optimal_inaccurate' and the box (hi[0] = 2.9) is accepted
    # without checking that it holds the points.
    sc = load_scenario(_load(tmp_path, scenario([[-3, -3], [-3, 3], [18, 0]], [18, 0, 0, 0], [0, 0, 0, 0])))
    c, cor = sc.constraints, sc.corridors[0]
    P = intersection(region_polytope(cor.region), Polytope.box(c.arena_lower, c.arena_upper))   # as build_corridor
    pts = np.array([cor.exit[:2], cor.entrance[:2]])
    Q = corridor_frame(pts[1], pts[0])
    try:
        lo, hi = region_box(Q, pts[0], P, pts)
    except SetsynthError:
        return                                                   # refusing is fine
    S = (pts - pts[0]) @ Q
    assert np.all(S >= lo - 1e-9) and np.all(S <= hi + 1e-9), (lo, hi, S)



def test_a_feasible_terminal_set_is_not_reported_as_too_large_a_disturbance(tmp_path):
    # 45 degrees, |d| <= 0.17: pipeline._terminal_exact (true U, B_d D, X_c) gives a proper T_0;
    # the frame's (U shrunk by 1/sqrt 2, W grown by sqrt 2 per axis) is empty (measured: exact
    # feasible up to 0.17, frame up to 0.16). Fixed if the build succeeds (fallback to the exact
    # terminal/recursion under synthesis: auto) or the error names the synthesis choice.
    t = np.radians(45.0)
    ax, ac = np.array([np.cos(t), np.sin(t)]), np.array([-np.sin(t), np.cos(t)])
    region = [-1.5 * ax - ac, 13.5 * ax - ac, 13.5 * ax + ac, -1.5 * ax + ac]
    path = _load(tmp_path, scenario(region, np.r_[12 * ax, 0, 0], [0, 0, 0, 0], dbox=(0.17, 0.17), max_sets=3))
    from setsynth.pipeline import _terminal_exact, disturbance_set, lift_positions, state_box
    sc = load_scenario(path)
    Xc = intersection(state_box(sc), lift_positions(region_polytope(sc.corridors[0].region), 4))
    _, O, _ = _terminal_exact(sc, sc.corridors[0], Xc, disturbance_set(sc), None)     # the true T_0 exists
    assert O.contains(np.zeros(4))
    try:
        build(path, tmp_path / "f.h5", progress=None)
    except ScenarioError as exc:
        assert "synthesis" in str(exc), str(exc)



def test_a_valid_entrance_state_is_inside_the_frame_constraints(tmp_path):
    # 45 degrees, entrance velocity (-1.2, -1.2) (|v_k| <= 2: valid, 1.7 m/s towards the exit,
    # 12 m away: it can stop in 2.9 m). The frame's velocity box is 2 / sqrt 2 = 1.41 per frame
    # axis, so the entrance (frame velocity -1.70 along the axis) is outside every T_j by
    # construction. Through the CLI: exit 0, 'stop saturated', T_31 misses the entrance by 0.28
    # (measured). Fixed if the construction keeps the entrance or the build says it cannot.
    t = np.radians(45.0)
    ax, ac = np.array([np.cos(t), np.sin(t)]), np.array([-np.sin(t), np.cos(t)])
    region = [-1.5 * ax - ac, 13.5 * ax - ac, 13.5 * ax + ac, -1.5 * ax + ac]
    sc = load_scenario(_load(tmp_path, scenario(region, np.r_[12 * ax, -1.2, -1.2], [0, 0, 0, 0], max_sets=1)))
    try:
        _, _, _, fr = _frame_of(sc, max_sets=0)
    except SetsynthError:
        return                                                   # refusing is fine
    x = sc.corridors[0].entrance
    z = np.kron(np.eye(2), fr.Q).T @ (x - sc.corridors[0].exit)
    assert np.all(z[:2] >= fr.lo) and np.all(z[:2] <= fr.hi) and np.all(np.abs(z[2:]) <= fr.v_half), (z, fr.v_half)



def test_entrance_at_the_exit_position_is_a_located_error(tmp_path):
    text = scenario([[-4, -4], [4, -4], [4, 4], [-4, 4]], [0, 0, 0.5, 0], [0, 0, 0, 0])
    with pytest.raises(ScenarioError) as err:
        build(_load(tmp_path, text), tmp_path / "f.h5", progress=None)
    assert err.value.key is not None and err.value.file is not None



def test_exact_facet_limit_message_is_true(tmp_path):
    text = scenario([[-2, -3], [20, -0.8], [20, 0.8], [-2, 3]], [19, 0.5, 0, 0], [0, 0, 0, 0], synthesis="exact")
    with pytest.raises(ScenarioError) as err:
        build(_load(tmp_path, text), tmp_path / "f.h5", progress=None)
    assert "no per-axis form" not in str(err.value)


@pytest.mark.slow

def test_vertex_enumeration_of_a_thin_frame_set_is_complete(tmp_path):
    # Ts = 0.1 at 30 degrees: T_14..T_17 have 64 facets (two 32-gons); cdd float returns
    # 985-996 of their 1024 vertices (measured). The vertex certificate sees the list incomplete and
    # enumerates again in GMP, so a valid family passes.
    sc = load_scenario(_load(tmp_path, scenario(ROT30, [18.62, 10.75, 0, 0], [0, 0, 0, 0], Ts=0.1)))
    F, fam, _, _ = _frame_of(sc, max_sets=17)
    T = fam.sets[17]
    s = np.linalg.norm(T.A, axis=1)
    H, h = T.A / s[:, None], T.b / s
    V = cdd_vertices(H, h, exact=True)
    assert vertex_completeness(H, h, V) <= 1e-6


def test_product_certificate_refuses_a_near_product_far_from_the_origin(tmp_path):
    # A certified frame family about an exit at (5000, 5000); one row of T_3 tilted by 5e-10 across
    # the axes. Its factors would drop the tilt and with it 5e-10 * 7000 m > cert of the support:
    # the product path must not take it (drift bound, docs/method.md §3); the vertex path decides.
    off = np.array([5000.0, 5000.0])
    region = np.array([[-1.5, -1.0], [10.0, -1.0], [10.0, 1.0], [-1.5, 1.0]]) + off
    text = scenario(region, np.r_[off + [8.0, 0.0], 0, 0], np.r_[off, 0, 0], max_sets=4)
    p = _load(tmp_path, text)
    build(p, tmp_path / "f.h5", progress=None)
    fam, fd = _fd(tmp_path / "f.h5")
    assert certify_family(fd).method == "product"
    sets = list(fd.sets)
    H, h = sets[3]
    H = H.copy()
    i = int(np.argmax(np.abs(H[:, 0])))
    H[i, 1] += 5e-10
    sets[3] = (H, h)
    tilted = FamilyData(**{**fd.__dict__, "sets": sets})
    assert certify_family(tilted).method == "vertices"
    assert certify_family(tilted, method="product").method == "vertices"


def test_interval_completeness_sees_a_missing_end():
    H, h = np.array([[1.0], [-1.0], [2.0]]), np.array([2.0, 1.0, 5.0])   # [-1, 2]
    assert _interval_completeness(H, h, np.array([[-1.0], [2.0]])) <= 1e-12
    assert _interval_completeness(H, h, np.array([[-1.0], [1.0]])) == pytest.approx(1.0)
    assert _interval_completeness(H, h, np.array([[0.0], [2.0]])) == pytest.approx(1.0)


def test_factor_detection_does_not_split_rows_that_couple_axes_weakly():
    # Two planar factors, then a row that couples them by 1e-6: no factorisation may be claimed
    # (a product certificate on it would check a different set).
    H = np.array([[1.0, 0, 0, 0], [-1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, -1.0, 0, 0],
                  [0, 0, 1.0, 0], [0, 0, -1.0, 0], [0, 0, 0, 1.0], [0, 0, 0, -1.0]])
    assert factor_subspaces(H) is not None and len(factor_subspaces(H)) == 4
    Hc = np.vstack([H, [1.0, 1e-6, 0, 0]])
    bases = factor_subspaces(Hc)
    assert bases is not None and len(bases) == 3                         # {x, y} one factor now
    assert any(E.shape[1] == 2 and np.allclose(np.abs(E[2:]), 0) for E in bases)


def test_product_certificate_refuses_a_gain_that_couples_the_axes(tmp_path):
    """F not mapping factors to factors: the product path must not be taken (and must not pass)."""
    sc = load_scenario(_load(tmp_path, scenario(ROT30, [6.0, 3.46, 0, 0], [0, 0, 0, 0])))
    F, fam, _, _ = _frame_of(sc)
    from setsynth.geometry import inscribed_ellipsoid
    ells = [inscribed_ellipsoid(T) for T in fam.sets]
    Xc = intersection(Polytope.box(np.r_[sc.constraints.arena_lower, -sc.constraints.velocity_box],
                                   np.r_[sc.constraints.arena_upper, sc.constraints.velocity_box]),
                      Polytope(np.hstack([region_polytope(sc.corridors[0].region).A, np.zeros((4, 2))]),
                               region_polytope(sc.corridors[0].region).b))
    fd = FamilyData(A=sc.model.A, B=sc.model.B, Bd=sc.model.B, d_box=sc.disturbance.box,
                    u_box=sc.constraints.input_box, Xc=(Xc.A, Xc.b), F=F, exit=np.zeros(4),
                    sets=[(T.A, T.b) for T in fam.sets], centers=np.array([E.center for E in ells]),
                    shapes=np.array([E.shape for E in ells]))
    good = certify_family(fd)
    assert good.method == "product" and good.passed, good.details
    Fc = F.copy()
    Fc[0, 1] += 0.05                                                    # u_x now sees the y position
    bad = certify_family(FamilyData(**{**fd.__dict__, "F": Fc}), method="product")
    assert bad.method == "vertices" and not bad.passed


@pytest.mark.parametrize("angle, kw", [
    pytest.param(133.0, {"ubox": (0.8, 0.3), "vbox": (3.0, 1.5)},      # anisotropic input and velocity boxes
                 marks=pytest.mark.slow),                              # (about 10 s: the vertex certificate)
    (317.0, {"Q": (10, 1, 1, 0.1), "R": (1, 30),                       # weights that differ per axis,
             "Bd": [[0.01, 0], [0, 0], [0.3, 0.2], [-0.1, 0.3]], "dbox": (0.1, 0.1)}),  # a coupled B_d != B
])
def test_odd_corridors_pass_the_independent_and_vertex_checks(tmp_path, angle, kw):
    t = np.radians(angle)
    ax, ac = np.array([np.cos(t), np.sin(t)]), np.array([-np.sin(t), np.cos(t)])
    L = 8.0
    region = [-1.5 * ax - ac, (L + 1.5) * ax - ac, (L + 1.5) * ax + ac, -1.5 * ax + ac]
    text = scenario(region, np.r_[L * ax, 0, 0], [0, 0, 0, 0], **kw)
    out = tmp_path / "f.h5"
    fams = build(_load(tmp_path, text), out, progress=None)
    assert fams["R"].family.stop_reason == "covered"
    fam, fd = _fd(out)
    worst = independent.check(fam, k=25)
    assert all(v <= 1e-6 for v in worst.values()), worst
    cert = certify_family(fd, method="vertices")
    assert cert.passed, cert.details


def test_vertical_3d_corridor_passes_the_independent_check(tmp_path):
    """corridor_frame's vertical branch (the world x axis as 'up'), through the CLI's build."""
    text = corridor_scenario(0.0, dim=3, elevation_deg=90.0, length=10.0)
    out = tmp_path / "v.h5"
    fams = build(_load(tmp_path, text), out, progress=None)
    assert fams["R"].family.stop_reason == "covered" and fams["R"].certificate.method == "product"
    Q = fams["R"].frame.Q
    assert np.allclose(Q[:, 0], [0, 0, 1]) and np.allclose(Q.T @ Q, np.eye(3))
    worst = independent.check(independent.load(out, "R"), k=20)
    assert all(v <= 1e-6 for v in worst.values()), worst


def test_max_sets_one_gives_a_certified_short_family(tmp_path):
    """max_sets hit at once: T_0, T_1 and stop 'max_sets', as the exact recursion does; certified."""
    text = scenario([[-1.5, -1], [8, -1], [8, 1], [-1.5, 1]], [7, 0.2, 0, 0], [0, 0, 0, 0], max_sets=1)
    out = tmp_path / "s.h5"
    fams = build(_load(tmp_path, text), out, progress=None)
    assert len(fams["R"].sets) == 2 and fams["R"].family.stop_reason == "max_sets"
    assert fams["R"].certificate.passed
    worst = independent.check(independent.load(out, "R"), k=20)
    assert all(v <= 1e-6 for v in worst.values()), worst


def test_the_facet_bound_holds_for_the_terminal_set(tmp_path):
    # max_facets = 8 against a 16-facet T_0: refused, naming the key (T_0 is not approximated)
    text = scenario(ROT30, [1.0, 0.577, 0, 0], [0, 0, 0, 0]).replace("    max_sets: 80\n",
                                                                     "    max_sets: 80\n    max_facets: 8\n")
    with pytest.raises(ScenarioError, match="T_0 has 16 facets > max_facets = 8") as err:
        build(_load(tmp_path, text), tmp_path / "f.h5", progress=None)
    assert err.value.key == "corridors[0].max_facets"


@pytest.mark.parametrize("bound", [16, 20, 24, 28])
def test_a_facet_bound_that_t0_meets_never_stops_the_build(tmp_path, bound):
    # C1's length at 30 degrees: T_0 has 16 facets. Every bound T_0 meets is kept by every set
    # (an axis that cannot be reduced keeps T_(j-1)^k: nested, one-step, bounded).
    sc = load_scenario(_load(tmp_path, scenario(ROT30, [18.62, 10.75, 0, 0], [0, 0, 0, 0], max_sets=40)))
    cor, m, c = sc.corridors[0], sc.model, sc.constraints
    P = intersection(region_polytope(cor.region), Polytope.box(c.arena_lower, c.arena_upper))
    F, fam, _, _ = frame_family(axis_form(m.A, m.B), sc.disturbance.Bd, sc.disturbance.box, c.input_box,
                                c.velocity_box, P, cor.entrance, cor.exit, Qw=sc.terminal.Q, Rw=sc.terminal.R,
                                max_sets=cor.max_sets, max_facets=bound)
    assert all(T.n_facets <= bound for T in fam.sets)
    from setsynth.geometry import inscribed_ellipsoid
    from setsynth.pipeline import lift_positions, state_box
    ells = [inscribed_ellipsoid(T) for T in fam.sets]
    Xc = intersection(state_box(sc), lift_positions(region_polytope(cor.region), 4))
    fd = FamilyData(A=m.A, B=m.B, Bd=sc.disturbance.Bd, d_box=sc.disturbance.box, u_box=c.input_box,
                    Xc=(Xc.A, Xc.b), F=F, exit=cor.exit, sets=[(T.A, T.b) for T in fam.sets],
                    centers=np.array([E.center for E in ells]), shapes=np.array([E.shape for E in ells]))
    assert certify_family(fd).passed


@pytest.mark.slow
def test_a_type_error_names_a_key_that_exists(tmp_path):
    # A mixed team in 3-D (62 degrees azimuth, 25 elevation); with the default bound it builds (every
    # set within 64 facets) and every family passes the independent check. With a bound below the
    # heavy type's T_0, the error names corridors[0].max_facets (a key of the file), not a key
    # under types.heavy that a type cannot have.
    text = corridor_scenario(62, dim=3, elevation_deg=25) + (
        "types:\n  heavy:\n    constraints: {input_box: [0.45, 0.4, 0.5], velocity_box: [1.8, 1.9, 1.5]}\n"
        "    disturbance: {box: [0.05, 0.04, 0.06]}\n  light: {}\n")
    fams = build(_load(tmp_path, text), tmp_path / "f.h5", progress=None)
    assert all(T.n_facets <= 64 for tf in fams.types.values() for cf in tf.corridors.values() for T in cf.sets)
    small = text.replace("    max_sets: 80\n", "    max_sets: 80\n    max_facets: 12\n")
    with pytest.raises(ScenarioError) as err:
        build(_load(tmp_path, small, "small.yaml"), tmp_path / "g.h5", progress=None)
    assert err.value.key == "corridors[0].max_facets", err.value.key
