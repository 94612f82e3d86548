"""3-D flight (issue 10, deliverable 2): scenario validation of point-list regions, the certified
rows against exact 3-D distances, the obstacle rows and geometry of convex polyhedra, and a 3-D
mission end to end checked from its run file."""
import copy
import itertools
import subprocess
import sys

import numpy as np
import pytest
from ruamel.yaml import YAML
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

from conftest import DATA
from setsynth.errors import ScenarioError
from setsynth.scenario import load_scenario, validate


# ------------------------------------------------------------------ exact distances, written apart
def dist_origin_hull(P) -> float:
    """Euclidean distance of the origin to the convex hull of 3-D points P (0 inside), by
    Carathéodory enumeration: the nearest point lies in a vertex, an edge or a triangle of hull
    vertices, whose affine projection of the origin is then inside it."""
    P = np.asarray(P, float)
    h = ConvexHull(P)
    if np.all(h.equations[:, 3] <= 1e-12):
        return 0.0
    V = P[h.vertices]
    best = float(np.min(np.linalg.norm(V, axis=1)))
    I = np.array(list(itertools.combinations(range(len(V)), 2)))
    a, e = V[I[:, 0]], V[I[:, 1]] - V[I[:, 0]]
    s = -np.sum(a * e, axis=1) / np.sum(e * e, axis=1)
    ok = (s >= 0) & (s <= 1)
    if ok.any():
        best = min(best, float(np.min(np.linalg.norm(a[ok] + s[ok, None] * e[ok], axis=1))))
    I = np.array(list(itertools.combinations(range(len(V)), 3)))
    a, e1, e2 = V[I[:, 0]], V[I[:, 1]] - V[I[:, 0]], V[I[:, 2]] - V[I[:, 0]]
    g11, g12, g22 = np.sum(e1 * e1, axis=1), np.sum(e1 * e2, axis=1), np.sum(e2 * e2, axis=1)
    r1, r2 = -np.sum(a * e1, axis=1), -np.sum(a * e2, axis=1)
    det = g11 * g22 - g12 ** 2
    keep = np.abs(det) > 1e-12
    s = np.where(keep, (g22 * r1 - g12 * r2) / np.where(keep, det, 1.0), -1.0)
    t = np.where(keep, (g11 * r2 - g12 * r1) / np.where(keep, det, 1.0), -1.0)
    ok = keep & (s >= 0) & (t >= 0) & (s + t <= 1)
    if ok.any():
        best = min(best, float(np.min(np.linalg.norm(a[ok] + s[ok, None] * e1[ok] + t[ok, None] * e2[ok], axis=1))))
    return best


def tube_distance(r, rj, V) -> float:
    """Distance between the sets r + conv V and rj + conv V."""
    return dist_origin_hull(((r + V)[:, None, :] - (rj + V)[None, :, :]).reshape(-1, 3))


def test_the_exact_distance_is_right_on_known_cases():
    cube = np.array(list(itertools.product((0.0, 1.0), repeat=3)))
    assert dist_origin_hull(cube + [2, 0, 0]) == pytest.approx(2.0)            # a facet
    assert dist_origin_hull(cube + [2, 2, 0]) == pytest.approx(np.sqrt(8))     # an edge
    assert dist_origin_hull(cube + [1, 1, 1]) == pytest.approx(np.sqrt(3))     # a vertex
    assert dist_origin_hull(cube - 0.5) == 0.0


TUBE = np.array(list(itertools.product((-0.6, 0.6), (-0.5, 0.5), (-0.4, 0.4))) + [[0.3, 0.6, 0.1]])


# ------------------------------------------------------------------ the rows (C) in 3-D
def test_certified_rows_keep_3d_tubes_apart_for_every_reference_in_the_ball():
    """(C) + (M) in 3-D: any r meeting the rows keeps r + PΞ_0 at least α_min from rj + PΞ_0 for
    every rj in the ball B(c, δa) — exactly: dist(r + S, rj + S) >= dist(0, r − c + S − S) − ‖rj − c‖,
    so the claim is dist(0, r − c + S − S) >= α_min + δa (the ball's worst point), no sampling."""
    from setsynth.runtime.separation import Shape, certify_rows
    rng = np.random.default_rng(11)
    sh = Shape(TUBE)
    amin, delta = 0.5, 0.25
    checked = tight = 0
    for _ in range(200):
        r0 = rng.uniform(-2, 2, 3)
        C = r0 + rng.uniform(-4, 4, size=(3, 3))
        ages = rng.integers(0, 5, 3)
        G, g, N, Q = certify_rows(sh, r0, C, ages, amin, delta)
        r = r0 + rng.uniform(-1.5, 1.5, 3)
        if np.any(G @ r > g):
            continue
        for c, a in zip(C, ages):
            dd = tube_distance(r, c, TUBE) - delta * a
            assert dd >= amin - 1e-9, (r, c, a, dd)
            checked += 1
            tight += dd < amin + 0.3
    assert checked > 150 and tight > 5                   # the rows were close to binding, not vacuous


def test_side_promise_rows_keep_3d_tubes_apart():
    """(C) with a side promise in 3-D: any r meeting the row is apart from every reference the other
    may have in B(c, δa) ∩ {e·ρ >= b} (sampled references, exact distances)."""
    from setsynth.runtime.separation import Shape, certify_rows
    rng = np.random.default_rng(7)
    sh = Shape(TUBE)
    e = np.array([0.0, 0.6, 0.8])
    used = 0
    for _ in range(150):
        c = rng.uniform(-1, 1, 3)
        b = float(e @ c)
        a = int(rng.integers(5, 60))                     # old knowledge: a big ball
        side = np.cross(e, [1.0, 0, 0])
        r0 = c + rng.uniform(-0.5, 0.5) * side - rng.uniform(2.0, 3.0) * e      # behind it
        G, g, N, _ = certify_rows(sh, r0, c[None], [a], 0.5, 0.25, (e[None], np.array([b]), np.array([True])))
        if not np.allclose(N[0], -e):
            continue
        used += 1
        r = r0 + rng.uniform(-0.2, 0.2, 3)
        if np.any(G @ r > g):
            continue
        rho = c + 0.25 * a * rng.normal(size=(200, 3)) * rng.uniform(0, 1, (200, 1)) ** (1 / 3) / 3
        rho = rho[(rho @ e >= b) & (np.linalg.norm(rho - c, axis=1) <= 0.25 * a)][:8]
        rho = np.vstack([rho, c + 0.25 * a * side / np.linalg.norm(side)])   # on the plane, far out
        for rj in rho:
            assert tube_distance(r, rj, TUBE) >= 0.5 - 1e-9
    assert used > 80                                      # the half-space row was the one chosen


def test_3d_diameter_bounds_every_width():
    from setsynth.runtime.separation import Shape
    rng = np.random.default_rng(4)
    sh = Shape(TUBE)
    N = rng.normal(size=(4000, 3))
    N /= np.linalg.norm(N, axis=1)[:, None]
    assert np.max(sh.width(N)) <= sh.diameter + 1e-12
    assert sh.diameter == pytest.approx(2 * np.linalg.norm([0.6, 0.5, 0.4]))
    inner = Shape(np.vstack([TUBE, [[0.1, 0.0, 0.0]]]))
    assert sorted(map(tuple, inner.hull_vertices)) == sorted(map(tuple, TUBE))   # the interior point is dropped


# ------------------------------------------------------------------ obstacles in 3-D
def _random_polytope(rng, centre, scale, k=9):
    return centre + scale * rng.normal(size=(k, 3))


def test_closest_point_and_depth_of_a_polyhedron():
    from setsynth.runtime.modes import closest_point
    from setsynth.runtime.obstacles import closest_point_3d, depth
    rng = np.random.default_rng(3)
    for _ in range(60):
        O = _random_polytope(rng, np.zeros(3), 1.0)
        p = rng.uniform(-3, 3, 3)
        q, inside = closest_point(O, p)
        q2, inside2 = closest_point_3d(O, p)
        assert np.array_equal(q, q2) and inside == inside2
        dd = dist_origin_hull(O - p)
        assert inside == (dd == 0.0)
        assert np.linalg.norm(q - p) == pytest.approx(dd, abs=1e-9)
        E = ConvexHull(O).equations
        assert np.max(E[:, :3] @ q + E[:, 3]) <= 1e-9               # q belongs to the obstacle
        # penetration depth: the distance to the boundary when inside
        dep = depth(O, p[None])[0]
        assert dep == pytest.approx(max(0.0, -np.max(E[:, :3] @ p + E[:, 3])), abs=1e-12)


def _overlap_depth(O, H):
    """Radius of the largest ball inside both hulls (<= 0: interiors disjoint), an LP."""
    rows = []
    for P in (O, H):
        E = ConvexHull(P).equations
        rows.append(E)
    E = np.vstack(rows)
    A = np.hstack([E[:, :3], np.ones((len(E), 1))])
    res = linprog([0, 0, 0, -1.0], A_ub=A, b_ub=-E[:, 3], bounds=[(None, None)] * 3 + [(None, 10.0)],
                  method="highs")
    return -res.fun


def test_obstacle_rows_in_3d_are_sound_and_use_the_best_plane():
    """The row keeps every r' that meets it (r' + S) out of the obstacle's interior (an LP of the
    overlap, independent of the row's support functions), and its room at r is the exact distance
    of r to O ⊕ (−S): no separating plane has more."""
    from setsynth.runtime.obstacles import facet_normals, obstacle_row
    from setsynth.runtime.separation import Shape
    rng = np.random.default_rng(5)
    sh = Shape(TUBE)
    edge_cases = 0
    for it in range(80):
        O = _random_polytope(rng, np.zeros(3), 0.8, k=6 + it % 6)
        r = rng.normal(size=3)
        r *= rng.uniform(2.0, 4.0) / np.linalg.norm(r)
        M = (O[:, None, :] - TUBE[None, :, :]).reshape(-1, 3)
        dist = dist_origin_hull(M - r)
        if dist == 0.0:
            continue
        n, off = obstacle_row(O, facet_normals(O), sh, r)
        assert np.linalg.norm(n) == pytest.approx(1.0)
        assert n @ r - off == pytest.approx(dist, abs=1e-7)          # the best plane
        # the facet normals and the tube's directions alone: less room in some cases
        W = np.vstack([facet_normals(O), sh.W])
        room = np.max(W @ r - (np.max(W @ O.T, axis=1) + sh.support(-W)))
        edge_cases += room < dist - 1e-3
        for _ in range(5):                                            # soundness on the row's boundary
            s = r + rng.normal(size=3)
            s += max(0.0, off - n @ s) * n                            # move onto the allowed side
            assert _overlap_depth(O, s + TUBE) <= 1e-7
    assert edge_cases > 5


def test_obstacle_rows_in_2d_are_unchanged():
    """In 2-D no exact best direction is added: the row is the best of the edge normals, the tube's
    directions and the closest-point normal, as before issue 10."""
    from setsynth.runtime.obstacles import facet_normals, obstacle_row
    from setsynth.runtime.separation import Shape
    V = np.array([[0.6, 0.6], [-0.6, 0.6], [-0.6, -0.6], [0.6, -0.6]])
    sh = Shape(V)
    O = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])
    n, off = obstacle_row(O, facet_normals(O), sh, np.array([1.0, -3.0]), np.array([0.0, -1.0]))
    assert np.allclose(n, [0, -1]) and off == pytest.approx(0.6)


# ------------------------------------------------------------------ scenario validation
def _load_text(text, tmp_path, name="s.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _doc():
    y = YAML(typ="rt")
    return y.load((DATA / "window3d.yaml").read_text())


def _dump(doc, tmp_path):
    import io
    y = YAML(typ="rt")
    buf = io.StringIO()
    y.dump(doc, buf)
    return _load_text(buf.getvalue(), tmp_path)


def test_3d_reference_files_validate():
    for name in ("window3d.yaml", "paper3d.yaml"):
        sc = load_scenario(DATA / name)
        assert sc.model.dim == 3 and sc.model.n == 6 and sc.model.m == 3
        assert all(c.region.shape[1] == 3 for c in sc.corridors)
        assert all(o.shape[1] == 3 for o in sc.obstacles)
        again = validate(YAML(typ="safe", pure=True).load(sc.canonical_yaml()))
        assert again.sha256() == sc.sha256() and again.to_data() == sc.to_data()


@pytest.mark.parametrize("case, key, match", [
    ("flat_region", "corridors[0].region", "span no volume"),
    ("line_region", "corridors[0].region", "span no volume"),
    ("three_points", "corridors[0].region", "at least 4 points"),
    ("flat_obstacle", "obstacles[1]", "span no volume"),
    ("planar_points", "corridors[0].region", r"shape \[\*, 3\]"),
    ("entrance_outside", "corridors[0].entrance", "outside the corridor region"),
    ("exit_outside", "corridors[0].exit", "outside the corridor region"),
    ("arena_two", "constraints.arena.lower", r"shape \[3\]"),
    ("start_in_obstacle", "team.start.2", r"inside obstacles\[0\]"),
])
def test_bad_3d_scenarios_name_file_line_and_key(tmp_path, case, key, match):
    doc = _doc()
    cor = doc["corridors"][0]
    if case == "flat_region":
        cor["region"] = [[x, y, 5.0] for x in (-1, 1) for y in (-1.5, 3.5)] + [[0, 0, 5.0]]
    elif case == "line_region":
        cor["region"] = [[0, y, 5.0] for y in (-1.5, 0, 1, 3.5)]
    elif case == "three_points":
        cor["region"] = [[-1, -1.5, 4], [1, -1.5, 4], [0, 3.5, 6]]
    elif case == "flat_obstacle":
        doc["obstacles"][1] = [[1, 0, z] for z in (0, 12)] + [[12, 0, z] for z in (0, 12)]
    elif case == "planar_points":
        cor["region"] = [[-1, -1.5], [1, -1.5], [1, 3.5], [-1, 3.5]]
    elif case == "entrance_outside":
        cor["entrance"] = [0, 0, 6.5, 0, 0, 0]           # above the window
    elif case == "exit_outside":
        cor["exit"] = [0, 2, 3.0, 0, 0, 0]
    elif case == "arena_two":
        doc["constraints"]["arena"]["lower"] = [-12, -16]
    elif case == "start_in_obstacle":
        doc["team"]["start"][2] = [-5, 1, 3]
    path = _dump(doc, tmp_path)
    with pytest.raises(ScenarioError, match=match) as ei:
        load_scenario(path)
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith(f"{path}:") and f": {key}: " in msg
    assert ei.value.line is not None


def test_a_flat_region_is_refused_by_the_cli_before_any_work(tmp_path):
    doc = _doc()
    doc["corridors"][0]["region"] = [[x, y, 5.0] for x in (-1, 1) for y in (-1.5, 3.5)]
    path = _dump(doc, tmp_path)
    out = tmp_path / "f.h5"
    r = subprocess.run([sys.executable, "-m", "setsynth.cli.main", "build", str(path), "-o", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stdout == ""
    assert len(r.stderr.strip().splitlines()) == 1 and "corridors[0].region" in r.stderr
    assert not out.exists()


def test_region_polytope_in_2d_and_3d():
    from setsynth.pipeline import polygon_polytope, region_polytope
    sq = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])
    P2, Q2 = region_polytope(sq), polygon_polytope(sq)
    assert np.array_equal(P2.A, Q2.A) and np.array_equal(P2.b, Q2.b)
    sc = load_scenario(DATA / "window3d.yaml")
    P = region_polytope(sc.corridors[0].region)
    assert P.n_facets == 6 and P.dim == 3                  # the box's six faces, coplanar triangles merged
    pts = np.array(sc.corridors[0].region)
    assert np.max(P.A @ pts.T - P.b[:, None]) <= 1e-12
    assert P.contains([0, 0, 5]) and not P.contains([0, 0, 6.01]) and not P.contains([1.01, 0, 5])
    # a tetrahedron with an interior point: the hull's four faces
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0.1, 0.1, 0.1]], float)
    assert region_polytope(tet).n_facets == 4


def test_2d_messages_are_unchanged(tmp_path):
    y = YAML(typ="rt")
    doc = y.load((DATA / "corridor_c1.yaml").read_text())
    doc["corridors"][0]["region"] = [[-5.3, -23], [-3.3, -23], [-4.3, -23]]
    with pytest.raises(ScenarioError, match="polygon is empty"):
        validate(copy.deepcopy(doc), file="c.yaml")


# ------------------------------------------------------------------ a 3-D mission end to end
@pytest.fixture(scope="module")
def window3d(tmp_path_factory):
    from setsynth.pipeline import build
    out = tmp_path_factory.mktemp("w3d") / "window3d.h5"
    return build(DATA / "window3d.yaml", out, progress=None)


def test_window3d_families_are_6d_and_certified(window3d):
    c = window3d["W"]
    assert all(T.dim == 6 for T in c.sets) and c.certificate.passed
    assert c.family.stop_reason == "covered"
    assert c.region.dim == 3


@pytest.fixture(scope="module")
def window3d_run(window3d, tmp_path_factory):
    """The window mission flown once under delays and losses: (run, run file)."""
    from setsynth.runtime import simulate
    out = tmp_path_factory.mktemp("w3drun") / "w.run.h5"
    return simulate(window3d.scenario, window3d, seed=2, delay=1, drop=0.2, output=out), out


def test_window3d_mission_is_safe_and_complete(window3d, window3d_run):
    from test_protocol import check_run_file
    sc = window3d.scenario
    run, out = window3d_run
    assert run.metrics["safe"] and run.metrics["complete"], run.metrics
    check_run_file(out, sc)
    z = run.state[:, :, 2]
    assert z.min() < 3.5 and z.max() > 6.5                 # it climbed to the window and on to the goal
    assert np.all(np.abs(run.heading[:, :, 2]) <= 1e-12)   # the grid keeps a horizontal heading
    # every UAV passed the wall through the window: at the wall's depth it was inside the window
    wall = (run.state[:, :, 1] > 0.0) & (run.state[:, :, 1] < 2.0)
    P = run.state[:, :, :3][wall]
    assert len(P) and np.all(np.abs(P[:, 0]) < 1.0) and np.all((P[:, 2] > 4.0) & (P[:, 2] < 6.0))


# ------------------------------------------------------------------ the figure in 3-D
def test_3d_figure_has_three_orthographic_views(window3d, window3d_run, tmp_path):
    pytest.importorskip("matplotlib")
    from matplotlib.patches import Polygon

    from setsynth.runtime import plot
    from setsynth.runtime.families import load_runtime_families
    sc = window3d.scenario
    run = window3d_run[0]
    cors, _, _ = load_runtime_families(window3d.path, sc)
    fig, views, tax, leg = plot.figure_layout_3d(run, [1.0, 1.5])
    assert set(views) == {"xy", "xz", "zy"} and len(tax) == 2
    for name, dims in plot.VIEWS.items():
        ax = views[name]
        plot.draw_background(ax, run, cors, dims=dims)
        lines = plot.draw_paths(ax, run, plot.uav_colors(3), dims=dims, detail=name == "xy")
        assert lines
        polys = [np.asarray(p.get_xy())[:-1] for p in ax.patches if isinstance(p, Polygon)]
        for ob in sc.obstacles:                     # every obstacle drawn as its projection on the view
            want = np.asarray(ob)[:, list(dims)]
            assert any(len(P) == 4 and np.allclose(sorted(map(tuple, P)), sorted(set(map(tuple, want))))
                       for P in polys), (name, want)
        # the paths drawn are the logged positions' coordinates of the view
        xy = [np.asarray(ln.get_xydata()) for ln in ax.get_lines() if len(ln.get_xydata()) == len(run.time)]
        assert any(np.allclose(L_, run.state[:, 0, list(dims)]) for L_ in xy)
        assert ax.get_xlabel() == f"$p_{'xyz'[dims[0]]}$ [m]" and ax.get_ylabel() == f"$p_{'xyz'[dims[1]]}$ [m]"
    # T_0 in the front view lies inside the window (the region's x–z projection)
    c = cors[0]
    V = plot.set_outline(c, 0, (0, 2))
    assert V is not None and np.all(np.abs(V[:, 0]) <= 1 + 1e-9)
    assert np.all((V[:, 1] >= 4 - 1e-9) & (V[:, 1] <= 6 + 1e-9))
    out = plot.plot_run(run, cors, tmp_path / "w.png")
    assert out.stat().st_size > 20_000


@pytest.mark.slow
def test_paper3d_mission_flies_safe_and_complete(tmp_path):
    """The 3-D reference mission: `setsynth build` and `setsynth run` exit 0, and the run file
    passes the outside check (about 30 s)."""
    from test_protocol import check_run_file
    fam, out = tmp_path / "p3.h5", tmp_path / "p3.run.h5"
    exe = [sys.executable, "-m", "setsynth.cli.main"]
    r = subprocess.run(exe + ["build", str(DATA / "paper3d.yaml"), "-o", str(fam)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "C1: 22 sets" in r.stdout and "C2: 21 sets" in r.stdout and "covered" in r.stdout
    r = subprocess.run(exe + ["run", str(DATA / "paper3d.yaml"), "--families", str(fam), "-o", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    check_run_file(out, load_scenario(DATA / "paper3d.yaml"))


def test_3d_assumptions_and_penetration_are_checked(window3d, window3d_run):
    """(A3) in 3-D: a region overlapping a wall piece, a start whose hold set reaches into a wall are
    refused before flight; a logged position inside a 3-D obstacle makes the run unsafe."""
    import copy as _copy
    import dataclasses

    from setsynth.runtime.assumptions import check_mission
    from setsynth.runtime.families import load_runtime_families
    from setsynth.runtime.metrics import compute_metrics
    from setsynth.runtime.team import Team
    sc = window3d.scenario
    cors, grid, _ = load_runtime_families(window3d.path, sc)
    check_mission(sc, Team(sc, cors, grid))                     # the file itself passes
    low = np.array(sc.corridors[0].region, float) - [0, 0, 0.5]   # the window's tunnel 0.5 m too low
    bad = dataclasses.replace(sc, corridors=(dataclasses.replace(sc.corridors[0], region=low),))
    with pytest.raises(ScenarioError, match="overlaps obstacles"):
        check_mission(bad, Team(bad, cors, grid))
    start = dict(sc.team.start)
    start[1] = np.array([0.0, -0.4, 3.0, 0, 0, 0])              # 0.4 m from the wall: the hold set reaches in
    bad = dataclasses.replace(sc, team=dataclasses.replace(sc.team, start=start))
    with pytest.raises(ScenarioError, match="meets obstacles"):
        check_mission(bad, Team(bad, cors, grid))
    run = _copy.copy(window3d_run[0])
    assert run.metrics["obstacle_penetration"] == 0.0
    run.state = run.state.copy()
    run.state[10, 0, :3] = [5.0, 1.0, 3.0]                       # inside wall piece 1, 1 m from its faces y = 0, 2
    m = compute_metrics(run, cors)
    assert m["obstacle_penetration"] == pytest.approx(1.0) and not m["safe"]


def test_3d_animation_has_an_altitude_panel(window3d, window3d_run, tmp_path):
    pytest.importorskip("matplotlib")
    from setsynth.runtime import animate as anim
    from setsynth.runtime.families import load_runtime_families
    run = window3d_run[0]
    cors, _, _ = load_runtime_families(window3d.path, window3d.scenario)
    scene = anim._Scene(run, cors, trail=10.0)
    try:
        axes = scene.fig.axes
        zax = [a for a in axes if a.get_ylabel() == "altitude $p_z$ [m]"]
        assert len(zax) == 1
        assert any(np.allclose(ln.get_ydata(), run.state[:, 0, 2]) for ln in zax[0].get_lines())
        scene.update(len(run.time) // 2)
        assert np.allclose(scene.dots.get_offsets(), run.state[len(run.time) // 2, :, :2])   # the top view
    finally:
        scene.close()
    n = anim.animate_run(run, cors, tmp_path / "w.gif", max_frames=4)
    assert n == 4 and (tmp_path / "w.gif").stat().st_size > 0
