"""Generated big-team scenarios (setsynth/generate.py, ``setsynth scenario grid``) and an outside
check of a big run file that scales (k-d tree, no O(L² T) arrays)."""
import shutil
import subprocess
import sys
import types

import h5py
import numpy as np
import pytest
from scipy.spatial import cKDTree

from conftest import DATA
from setsynth.errors import ScenarioError
from setsynth.generate import grid_scenario, level_sizes
from setsynth.scenario import load_scenario


def _load(tmp_path, text, name="g.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return load_scenario(p)


# ------------------------------------------------------------------ an outside check of a big run file
def check_big_run(path, sc):
    """From the run file alone, with a k-d tree per step: no pair closer than α_min at any logged
    step; every UAV aggregated and disaggregated every corridor (in that order); the run ended in
    formation at the goal (leader in B(x_f, 1) in full state, every follower within 1 m of its slot =
    predecessor + spacing ((lat − lat_pre) right − (level − level_pre) heading), every speed <= 0.2 m/s)."""
    with h5py.File(path, "r") as f:
        X = f["uav/state"][()]
        ev = f["events"][()]
        ids = [int(u) for u in f["uav"].attrs["ids"]]
        level, pre, lat = f["uav/level"][-1], f["uav/predecessor"][-1], f["uav/lateral"][-1]
        heading = f["uav/heading"][-1]
        spacing = float(f["protocol"].attrs["spacing"])
    d = sc.model.dim
    P = X[:, :, :d]
    below = np.nextafter(sc.alpha_min, 0.0)          # query_pairs(r) returns pairs with distance <= r
    for t, p in enumerate(P):
        close = cKDTree(p).query_pairs(below, output_type="ndarray")
        assert len(close) == 0, f"step {t}: UAVs {[(ids[a], ids[b]) for a, b in close[:5]]} closer than alpha_min"
    for c in (c.name.encode() for c in sc.corridors):
        for u in ids:
            ta = ev["t"][(ev["uav"] == u) & (ev["kind"] == b"aggregate") & (ev["corridor"] == c)]
            td = ev["t"][(ev["uav"] == u) & (ev["kind"] == b"disaggregate") & (ev["corridor"] == c)]
            assert len(ta) == 1 and len(td) == 1 and ta[0] < td[0], (u, c, ta, td)
    xf = X[-1]
    row = {u: k for k, u in enumerate(ids)}
    assert np.sum(level == 1) == 1
    assert np.linalg.norm(xf[int(np.flatnonzero(level == 1)[0])] - sc.team.goal) <= 1.0
    assert np.all(np.linalg.norm(xf[:, d:], axis=1) <= 0.2)
    for k in np.flatnonzero(level > 1):
        q, h = row[int(pre[k])], heading[k]
        right = np.array([h[1], -h[0]])
        slot = xf[q, :d] + spacing * ((lat[k] - lat[q]) * right - (level[k] - level[q]) * h)   # Δlevel 1 or 0
        assert np.linalg.norm(xf[k, :d] - slot) <= 1.0, (ids[k], xf[k, :d], slot)


# ------------------------------------------------------------------ the generator
@pytest.mark.parametrize("n,w", [(1, 1), (2, 4), (5, 2), (10, 3), (37, 6), (100, 10), (250, 16)])
@pytest.mark.parametrize("corridor", [True, False])
def test_generated_scenarios_load_and_start_on_the_formation_rule(tmp_path, n, w, corridor):
    from setsynth.runtime.metrics import formation_errors
    from setsynth.runtime.topology import topology
    sc = _load(tmp_path, grid_scenario(n, w, corridor=corridor))
    sizes = [len(lv) for lv in sc.team.levels]
    assert sizes == level_sizes(n, w) and sum(sizes) == n and sizes[0] == 1
    assert all(s == w for s in sizes[1:-1]) and 1 <= sizes[-1] <= w if n > 1 else sizes == [1]
    order = [u for lv in sc.team.levels for u in lv]
    topo = topology(order, sizes)
    ids = sorted(sc.team.start)
    x = np.array([sc.team.start[u] for u in ids])
    lvl = np.array([topo[u][0] for u in ids])
    pre = np.array([topo[u][1] or 0 for u in ids])
    lat = np.array([topo[u][2] for u in ids])
    err = formation_errors(x, lvl, pre, lat, np.tile([0.0, 1.0], (n, 1)), ids, sc, sc.team.spacing)
    assert np.all(err[lvl > 1] <= 1e-9)                       # every follower on its slot
    assert np.all(x[:, 2:] == 0)                              # at rest
    # the corridor is on the route, ahead of the leader, walls on both sides; the goal past the exit
    c = sc.corridors[0]
    lead = sc.team.start[1][:2]
    assert c.entrance[0] == lead[0] == c.exit[0] and c.exit[1] > c.entrance[1] > lead[1] + 6.5
    assert c.entrance[1] - lead[1] >= (12.0 if corridor else 1000.0) - 1e-9
    assert sc.team.goal[1] > c.exit[1] if corridor else True
    assert len(sc.obstacles) == 2
    for ob in sc.obstacles:                                  # the walls close the arena's width
        assert min(ob[:, 0]) == sc.constraints.arena_lower[0] or max(ob[:, 0]) == sc.constraints.arena_upper[0]


@pytest.mark.parametrize("bad", [dict(n_uav=0, level_width=3), dict(n_uav=5, level_width=0),
                                 dict(n_uav=2.5, level_width=3), dict(n_uav=5, level_width=2, spacing=-1.0),
                                 dict(n_uav=5, level_width=2, comm_radius=0.0)])
def test_generator_rejects_bad_arguments(bad):
    with pytest.raises(ValueError, match="must be"):
        grid_scenario(**bad)


# ------------------------------------------------------------------ a built generated mission
@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A generated 5-UAV crossing (communication radius over the whole mission), built once."""
    from setsynth.pipeline import build
    d = tmp_path_factory.mktemp("gen")
    p = d / "g5.yaml"
    p.write_text(grid_scenario(5, 2, corridor=True, comm_radius=100.0, relay_radius=1.0))
    return build(p, d / "g5.h5", progress=None)


def _tube_team(fams):
    """What ``assumptions.check_start_pairs`` needs of a team: the starts and the hold set's shape."""
    from setsynth.runtime.families import load_runtime_families
    from setsynth.runtime.separation import Shape
    _, grid, _ = load_runtime_families(fams.path, fams.scenario)
    return Shape(np.asarray(grid.vertices)[:, :fams.scenario.model.dim])


@pytest.mark.parametrize("n,w", [(2, 1), (12, 3), (60, 8), (200, 14)])
def test_generated_starts_pass_the_protocols_start_check(tmp_path, small, n, w):
    """(A3) of docs §7 — every pair of start hold sets α_min apart — with the runtime's own check
    and the Ξ_0 of the generator's model (every generated scenario shares it)."""
    from setsynth.runtime.assumptions import check_start_pairs as _check_starts
    shape = _tube_team(small)
    sc = _load(tmp_path, grid_scenario(n, w))
    team = types.SimpleNamespace(starts={u: v[:2] for u, v in sc.team.start.items()}, shape=shape)
    _check_starts(sc, team)                                   # raises ScenarioError if not
    tight = _load(tmp_path, grid_scenario(n, w, spacing=1.6), "tight.yaml")
    with pytest.raises(ScenarioError, match="start too close"):
        _check_starts(tight, types.SimpleNamespace(starts={u: v[:2] for u, v in tight.team.start.items()},
                                                   shape=shape))


def test_generated_mission_crosses_and_passes_the_outside_check(small, tmp_path):
    from test_protocol import check_run_file

    from setsynth.runtime import simulate
    out = tmp_path / "g5.run.h5"
    run = simulate(small.scenario, small, seed=0, output=out)
    assert run.metrics["safe"] and run.metrics["complete"], run.metrics
    check_big_run(out, small.scenario)
    check_run_file(out, small.scenario)
    # the check fails on a run file with a collision, a missing crossing, or a team out of formation
    for what in ("collide", "no_dis", "slot"):
        bad = tmp_path / f"{what}.h5"
        shutil.copy(out, bad)
        with h5py.File(bad, "r+") as f:
            if what == "collide":
                X = f["uav/state"][()]
                X[7, 2, :2] = X[7, 1, :2] + [0.3, 0.0]
                f["uav/state"][...] = X
            elif what == "no_dis":
                ev = f["events"][()]
                del f["events"]
                f["events"] = ev[~((ev["uav"] == 3) & (ev["kind"] == b"disaggregate"))]
            else:
                X = f["uav/state"][()]
                X[-1, 4, :2] += [1.5, 0.0]
                f["uav/state"][...] = X
        with pytest.raises(AssertionError):
            check_big_run(bad, small.scenario)


# ------------------------------------------------------------------ the command
def _cli(*args):
    return subprocess.run([sys.executable, "-m", "setsynth.cli.main", *map(str, args)], capture_output=True,
                          text=True)


def test_scenario_grid_command(tmp_path):
    out = tmp_path / "big.yaml"
    r = _cli("scenario", "grid", "--uavs", 23, "--width", 5, "-o", out)
    assert r.returncode == 0, r.stderr
    sc = load_scenario(out)
    assert len(sc.team.start) == 23 and [len(lv) for lv in sc.team.levels] == [1, 5, 5, 5, 5, 2]
    r = _cli("scenario", "grid", "--uavs", 9, "--width", 3, "--no-corridor")
    assert r.returncode == 0 and "levels: [[1], [2, 3, 4], [5, 6, 7], [8, 9]]" in r.stdout
    bad = tmp_path / "bad.yaml"
    r = _cli("scenario", "grid", "--uavs", 0, "--width", 3, "-o", bad)
    assert r.returncode == 2 and not bad.exists() and len(r.stderr.strip().splitlines()) == 1
    assert "uavs" in r.stderr
    r = _cli("scenario", "grid", "--uavs", 5, "--width", 2, "-o", tmp_path / "no" / "dir.yaml")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "no/dir.yaml" in r.stderr
    r = _cli("scenario", "grid", "--uavs", 9, "--width", 3, "--relay-max", 4)
    assert r.returncode == 0 and "relay_max: 4" in r.stdout and "--relay-max 4" in r.stdout
    r = _cli("scenario", "grid", "--uavs", 9, "--width", 3, "--relay-max", 0, "-o", bad)
    assert r.returncode == 2 and not bad.exists() and "--relay-max" in r.stderr


def test_team100_file_is_the_generators_output(tmp_path):
    """data/team100.yaml is what its header command writes (so it can be regenerated)."""
    text = (DATA / "team100.yaml").read_text()
    assert text == grid_scenario(100, 10, corridor=True, name="team100", comm_radius=100.0)
    sc = load_scenario(DATA / "team100.yaml")
    assert len(sc.team.start) == 100 and max(len(lv) for lv in sc.team.levels) == 10


@pytest.mark.slow
def test_team100_mission_is_safe_and_complete(tmp_path):
    """The 100-UAV mission (a corridor on the route): build, fly, and check the run file from outside."""
    from test_protocol import check_run_file

    from setsynth.pipeline import build
    from setsynth.runtime import simulate
    fams = build(DATA / "team100.yaml", tmp_path / "f.h5", progress=None)
    out = tmp_path / "team100.run.h5"
    run = simulate(fams.scenario, fams, output=out)
    assert run.metrics["safe"] and run.metrics["complete"], run.metrics
    check_big_run(out, fams.scenario)
    check_run_file(out, fams.scenario)


@pytest.mark.parametrize("L, W", [(1000, 32), (51, 25), (100, 10), (10, 3)])
def test_a_wide_generated_team_gets_a_relay_radius_that_spans_it(tmp_path, L, W):
    """The generator's default relay radius (docs §7.8, "Bounded relays"): at least the largest
    distance between two starts when the team is wider than 2 · comm (else the scenario default);
    an explicit --relay-radius wins."""
    sc = _load(tmp_path, grid_scenario(L, W, corridor=False))
    P = np.array([sc.team.start[i][:2] for i in sorted(sc.team.start)])
    span = max(np.linalg.norm(P - p, axis=1).max() for p in P[:: max(1, L // 200)])
    if span > 2.0 * sc.comm_radius:
        assert sc.relay_radius is not None and sc.relay_radius >= span
        assert sc.relay_radius <= span + 60.0            # the bounding box's diagonal, not the arena's
    else:
        assert sc.relay_radius is None
    assert _load(tmp_path, grid_scenario(L, W, corridor=False, relay_radius=7.0), "h.yaml").relay_radius == 7.0


@pytest.mark.parametrize("L, W, budget", [(1000, 32, 32), (3000, 55, 56), (100, 10, 16), (51, 25, 16), (10, 3, 16)])
def test_a_spanning_relay_radius_comes_with_a_relay_budget_growing_with_the_team(tmp_path, L, W, budget):
    """docs §7.8, "Relay budget": with the spanning relay radius, relay_max = 8 ⌈√L / 8⌉ (never below the
    default 16, which is then not written); an explicit relay_max wins, and an explicit relay radius
    keeps the default budget."""
    sc = _load(tmp_path, grid_scenario(L, W, corridor=False))
    assert sc.relay_max == budget
    assert ("relay_max" in grid_scenario(L, W, corridor=False)) == (budget != 16)
    assert _load(tmp_path, grid_scenario(L, W, corridor=False, relay_max=5), "h.yaml").relay_max == 5
    assert _load(tmp_path, grid_scenario(L, W, corridor=False, relay_radius=300.0), "k.yaml").relay_max == 16
