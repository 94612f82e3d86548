"""Heterogeneous teams (issue 10, deliverable 3): UAV types in the scenario, families per
(corridor, type), and a mixed mission flown with per-UAV tubes, gains and reaches."""
import numpy as np
import pytest

from conftest import DATA
from setsynth.errors import ScenarioError
from setsynth.scenario import load_scenario

MIXED = (DATA / "mixed.yaml").read_text()


# ------------------------------------------------------------------ scenario
def _load(tmp_path, text):
    p = tmp_path / "s.yaml"
    p.write_text(text)
    return p, load_scenario(p)


def test_mixed_scenario_loads():
    sc = load_scenario(DATA / "mixed.yaml")
    assert sc.type_names() == ["heavy"] and sc.team.types == {4: "heavy", 5: "heavy"}
    assert sc.type_of(4) == "heavy" and sc.type_of(1) is None
    h = sc.type_view("heavy")
    assert np.allclose(h.constraints.input_box, 0.4) and np.allclose(h.disturbance.box, 0.07)
    assert np.array_equal(h.model.A, sc.model.A) and np.array_equal(h.disturbance.Bd, sc.model.B)
    assert h.types == () and np.array_equal(h.constraints.arena_lower, sc.constraints.arena_lower)


@pytest.mark.parametrize("old,new,key,msg", [
    ("  types: {4: heavy, 5: heavy}", "  types: {4: heavy, 5: light}", "team.types.5", "unknown type 'light'"),
    ("  types: {4: heavy, 5: heavy}", "  types: {4: heavy, 9: heavy}", "team.types.9", "not a UAV id"),
    ("    disturbance: {box: [0.07, 0.07]}", "    disturbance: {box: [0.07, -0.07]}",
     "types.heavy.disturbance.box", ">= 0"),
    ("    constraints: {input_box: [0.4, 0.4]}", "    constraints: {input_box: [0.4, 0.4, 0.4]}",
     "types.heavy.constraints.input_box", "shape [2]"),
    ("    constraints: {input_box: [0.4, 0.4]}", "    constraints: {input_box: [0.4, 0.4]}\n    mass: 3",
     "types.heavy.mass", "unknown key"),
    ("    constraints: {input_box: [0.4, 0.4]}", "    model: {kind: double_integrator, dim: 2, Ts: 0.25}",
     "types.heavy.model", "Ts"),
    ("    constraints: {input_box: [0.4, 0.4]}", "    model: {kind: double_integrator, dim: 3, Ts: 0.5}",
     "types.heavy.model", "dim"),
    ("  heavy:\n", "  9heavy:\n", "types.9heavy", "identifier"),
])
def test_bad_types_are_one_line_naming_file_line_key(tmp_path, old, new, key, msg):
    assert old in MIXED
    p = tmp_path / "bad.yaml"
    p.write_text(MIXED.replace(old, new))
    with pytest.raises(ScenarioError) as e:
        load_scenario(p)
    text = str(e.value)
    assert "\n" not in text and text.startswith(f"{p}:") and f": {key}:" in text and msg in text, text
    assert e.value.line is not None, text


def test_type_hashes(tmp_path):
    """Types are offline (they change the families), team.types is run-only, and a file without
    types keeps its hash (the reference's offline hash is that of the mixed file minus types)."""
    mixed = load_scenario(DATA / "mixed.yaml")
    ref = load_scenario(DATA / "paper_fig3.yaml")
    _, other_box = _load(tmp_path, MIXED.replace("box: [0.07, 0.07]", "box: [0.06, 0.07]"))
    assert other_box.offline_sha256() != mixed.offline_sha256()
    _, other_uav = _load(tmp_path, MIXED.replace("types: {4: heavy, 5: heavy}", "types: {5: heavy}"))
    assert other_uav.offline_sha256() == mixed.offline_sha256() and other_uav.sha256() != mixed.sha256()
    plain = MIXED.split("types:\n  heavy:")[0].replace("  types: {4: heavy, 5: heavy}", "")
    _, no_types = _load(tmp_path, plain.replace("name: mixed", "name: paper-fig3"))
    assert no_types.offline_sha256() == ref.offline_sha256() and no_types.sha256() == ref.sha256()
    assert "types" not in ref.to_data() and "types" not in ref.to_data()["team"]


def test_canonical_form_round_trips(tmp_path):
    from ruamel.yaml import YAML

    from setsynth.scenario import validate
    sc = load_scenario(DATA / "mixed.yaml")
    again = validate(YAML(typ="safe", pure=True).load(sc.canonical_yaml()))
    assert again.sha256() == sc.sha256() and again.team.types == sc.team.types
    assert validate(sc.to_data()).sha256() == sc.sha256()        # string UAV ids (JSON) too


# ------------------------------------------------------------------ offline: families per (corridor, type)
@pytest.fixture(scope="module")
def mixed(tmp_path_factory, reference):
    """The mixed team's families. Its top level is the reference's (same offline data but the
    types), so only the heavy type is built here (``pipeline.build_type``, as ``build`` does);
    ``test_cli_builds_and_flies_the_mixed_mission`` (slow) runs the whole ``setsynth build``."""
    from setsynth.family_types import Families
    from setsynth.pipeline import build_type
    from setsynth.store import read_families, write_families
    sc = load_scenario(DATA / "mixed.yaml")
    assert sc.type_view(None).offline_sha256() == reference.scenario.offline_sha256()
    out = tmp_path_factory.mktemp("mixed") / "mixed.h5"
    write_families(out, Families(sc, reference.corridors, reference.grid, out, False, {},
                                 {"heavy": build_type(sc, "heavy")}))
    return read_families(out, expect_offline_sha=sc.offline_sha256())


@pytest.mark.slow
def test_cli_builds_and_flies_the_mixed_mission(tmp_path):
    """`setsynth build` then `setsynth run` on data/mixed.yaml: certified, safe and complete, exit 0."""
    import subprocess
    import sys
    fam, run = tmp_path / "m.h5", tmp_path / "m.run.h5"
    r = subprocess.run([sys.executable, "-m", "setsynth.cli.main", "build", str(DATA / "mixed.yaml"), "-o", str(fam)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "-m", "setsynth.cli.main", "run", str(DATA / "mixed.yaml"), "--families",
                        str(fam), "-o", str(run)], capture_output=True, text=True)
    assert r.returncode == 0 and "safe and complete" in r.stdout, (r.stdout, r.stderr)
    sys.path.insert(0, str(DATA.parent / "tests"))
    from test_protocol import check_run_file
    check_run_file(run, load_scenario(DATA / "mixed.yaml"))


def test_type_families_are_stored_as_the_contract_lays_out(mixed):
    import h5py
    with h5py.File(mixed.path, "r") as f:
        for c in ("C1", "C2"):
            t = f[f"corridors/{c}/types/heavy"]
            for k in ("F", "sets/00", "ellipsoids/center", "ellipsoids/shape", "certificates",
                      "model/A", "model/B", "model/Bd", "model/U/A", "model/U/b", "model/D/A", "model/D/b",
                      "Xc/A", "Xc/b"):
                assert k in t, (c, k)
            assert np.allclose(t["model/U/b"][()], 0.4) and np.allclose(t["model/D/b"][()], 0.07)
            assert np.allclose(f["model/U/b"][()], 0.5) and np.allclose(f["model/D/b"][()], 0.05)
            assert all(bool(t["certificates"].attrs[a]) for a in ("rpi", "inside_Xc", "one_step", "nested",
                                                                 "ellipsoid_inside"))
            assert sorted(f[f"corridors/{c}/chain"], key=int) == ["1", "2", "3", "4", "5"]
        g = f["grid/types/heavy"]
        assert {"K", "Xi0"} <= set(g) and "vertices" in g["Xi0"]
        assert np.max(np.abs(g["Xi0/vertices"][()][:, :2])) > np.max(np.abs(f["grid/Xi0/vertices"][()][:, :2]))


def test_type_families_round_trip(mixed):
    from setsynth.store import read_families
    back = read_families(mixed.path, expect_offline_sha=mixed.scenario.offline_sha256())
    assert list(back.types) == ["heavy"]
    for c in ("C1", "C2"):
        a, b = mixed.types["heavy"][c], back.types["heavy"][c]
        assert len(a.sets) == len(b.sets) and a.family.stop_reason == b.family.stop_reason
        for P, Q in zip(a.sets, b.sets):
            assert np.array_equal(P.A, Q.A) and np.array_equal(P.b, Q.b)
        assert np.array_equal(a.F, b.F) and np.array_equal(a.Xc.b, b.Xc.b)
        assert np.allclose([E.center for E in a.ellipsoids], [E.center for E in b.ellipsoids])
        assert b.certificate.passed and b.certificate.max_residual == a.certificate.max_residual
        # the type's family is its own: other input box, other sets
        assert len(b.sets) != len(back[c].sets) or not np.array_equal(b.sets[0].b, back[c].sets[0].b)
    ga, gb = mixed.types["heavy"].grid, back.types["heavy"].grid
    assert np.array_equal(ga.K, gb.K) and np.array_equal(ga.Xi0.b, gb.Xi0.b)


def test_a_file_without_types_is_unchanged(reference):
    import h5py
    with h5py.File(reference.path, "r") as f:
        assert "types" not in f["grid"] and all("types" not in f[f"corridors/{c}"] for c in ("C1", "C2"))
    assert reference.types == {}


def test_a_tampered_type_model_is_refused(mixed, tmp_path):
    import shutil

    import h5py

    from setsynth.errors import StoreError
    from setsynth.store import read_families
    p = tmp_path / "t.h5"
    shutil.copy(mixed.path, p)
    with h5py.File(p, "a") as f:
        f["corridors/C2/types/heavy/model/B"][0, 0] = 0.2
    with pytest.raises(StoreError, match="types/heavy/model/B"):
        read_families(p)


@pytest.mark.parametrize("corridor", ["C1", pytest.param("C2", marks=pytest.mark.slow)])
def test_type_families_pass_the_sampling_oracle(mixed, corridor):
    """The sampling oracle of tests/independent.py on each type's family (its own model and boxes)."""
    import independent
    worst = independent.check(independent.load_type(mixed.path, corridor, "heavy"), k=20)
    assert all(v <= 1e-7 for v in worst.values()), worst


@pytest.mark.parametrize("corridor", ["C1", pytest.param("C2", marks=pytest.mark.slow)])
def test_type_families_pass_the_certificates(mixed, corridor):
    """The certificates (setsynth.certify) re-run on the stored arrays of each type's family, with
    the type's own model, U, D and Xc read from its group."""
    import independent

    from setsynth.certify import certify_family
    from setsynth.certify.checks import FamilyData
    fam = independent.load_type(mixed.path, corridor, "heavy")
    data = FamilyData(A=fam["A"], B=fam["B"], Bd=fam["Bd"], d_box=independent.box_half(fam["D"]),
                      u_box=independent.box_half(fam["U"]), Xc=fam["Xc"], F=fam["F"], exit=fam["exit"],
                      sets=fam["sets"], centers=fam["centers"], shapes=fam["shapes"])
    assert certify_family(data).passed
    # the same sets do not pass with the top level's (larger) input box swapped for a smaller one:
    # the check depends on the type's data
    small = FamilyData(**{**data.__dict__, "u_box": 0.5 * data.u_box})
    assert not certify_family(small).passed


def test_an_empty_type_terminal_set_names_the_type(tmp_path):
    from setsynth.pipeline import build_type
    _, sc = _load(tmp_path, MIXED.replace("disturbance: {box: [0.07, 0.07]}", "disturbance: {box: [0.45, 0.45]}"))
    with pytest.raises(ScenarioError) as e:
        build_type(sc, "heavy")
    assert e.value.key == "types.heavy.disturbance.box" and "type heavy" in str(e.value), str(e.value)


# ------------------------------------------------------------------ runtime: the mixed mission
def test_each_uav_flies_its_own_type(mixed):
    from setsynth.runtime.agent import Agent
    from setsynth.runtime.families import load_runtime_families, load_runtime_types
    from setsynth.runtime.team import Team
    sc = mixed.scenario
    cors, grid, _ = load_runtime_families(mixed.path, sc)
    team = Team(sc, cors, grid, load_runtime_types(mixed.path, sc))
    light, heavy = Agent(1, team, sc.team.start[1]), Agent(4, team, sc.team.start[4])
    assert np.allclose(light.T.model.u_box, 0.5) and np.allclose(heavy.T.model.u_box, 0.4)
    assert np.allclose(heavy.T.model.d_box, 0.07)
    assert np.array_equal(heavy.T.tube.K, mixed.types["heavy"].grid.K)
    assert np.array_equal(light.T.tube.K, mixed.grid.K)
    assert len(heavy.T.corridors[0].sets) == len(mixed.types["heavy"]["C1"].sets) != len(light.T.corridors[0].sets)
    assert heavy.T.delta > light.T.delta and heavy.T.shape.diameter > light.T.shape.diameter
    # against UAV 4 (heavy), UAV 1 uses 4's δ and the pair shape, whose widths are the averages
    row = list(light.know.ids).index(4)
    assert light._delta_j[row] == heavy.T.delta
    pair = team.pair_shape_of(1, 4)
    n = np.random.default_rng(0).normal(size=(50, 2))
    n /= np.linalg.norm(n, axis=1)[:, None]
    assert np.allclose(pair.width(n), 0.5 * (light.T.shape.width(n) + heavy.T.shape.width(n)))
    # the formation spacing is the largest pair's
    assert team.spacing >= pair.diameter + sc.alpha_min + heavy.T.delta * (1 + team.max_delay)


def _fly(mixed, tmp_path, **kw):
    from setsynth.runtime import simulate
    out = tmp_path / "mixed.run.h5"
    run = simulate(mixed.scenario, mixed, output=out, **kw)
    return run, out


def test_mixed_mission_safe_complete_and_checked_from_its_run_file(mixed, tmp_path):
    import sys

    import h5py
    sys.path.insert(0, str(DATA.parent / "tests"))
    from test_protocol import check_run_file
    run, out = _fly(mixed, tmp_path, seed=0, delay=1, drop=0.1)
    assert run.metrics["safe"] and run.metrics["complete"], run.metrics
    check_run_file(out, mixed.scenario)
    with h5py.File(out, "r") as f:
        assert [str(t) for t in f["uav"].attrs["types"]] == ["", "", "", "heavy", "heavy"]
        assert np.max(np.abs(f["protocol/types/heavy/tube_vertices"][()])) > np.max(
            np.abs(f["protocol/top_tube_vertices"][()]))
    # the heavy UAVs' inputs stay in their own (smaller) box
    U, X, sc = run.input, run.state, mixed.scenario
    assert np.max(np.abs(U[:, 3:5])) <= 0.4 + 1e-9 and np.max(np.abs(U[:, :3])) <= 0.5 + 1e-9
    # the plants: the disturbance each UAV really got, recovered from its states and inputs, lies in
    # its own box, and the heavy ones got the stronger gusts (uniform in |d| <= 0.07)
    A, B = sc.model.A, sc.model.B
    W = X[1:] - X[:-1] @ A.T - U @ B.T                          # = Bd d, (T-1, L, n)
    dist = np.linalg.lstsq(B, W.reshape(-1, 4).T, rcond=None)[0].T.reshape(len(U), 5, 2)
    assert np.allclose(np.einsum("ij,tkj->tki", B, dist), W, atol=1e-12)
    assert np.max(np.abs(dist[:, :3])) <= 0.05 + 1e-9 and 0.06 < np.max(np.abs(dist[:, 3:])) <= 0.07 + 1e-9


def test_one_sigma_for_every_uav_is_caught_by_the_evidence(mixed, tmp_path, monkeypatch):
    """Break the per-pair margin — every pair certified with the top level's tube, as if every UAV
    were light — and the outside check of the run file sees bounds larger than the true distance
    between the tubes (the heavy UAVs' tubes are wider)."""
    import sys
    sys.path.insert(0, str(DATA.parent / "tests"))
    from test_protocol import bound_excess, check_run_file

    from setsynth.runtime.team import Team
    _, ok = _fly(mixed, tmp_path, seed=2, steps=200)
    assert bound_excess(ok) <= 1e-9
    monkeypatch.setattr(Team, "pair_shape", lambda self, a, b: self.kinds[None].shape)
    _, bad = _fly(mixed, tmp_path, seed=2, steps=200)
    assert bound_excess(bad) > 0.05
    with pytest.raises(AssertionError):
        check_run_file(bad, mixed.scenario, expect_complete=False)


def test_own_delta_for_every_uav_is_caught_by_the_evidence(mixed, tmp_path, monkeypatch):
    """Break the other's motion bound — certify against every UAV's disk with one's own δ, so a
    light UAV under-estimates how far a heavy one (larger δ) may have moved — and the outside
    check sees bounds larger than the true distance between the tubes."""
    import sys
    sys.path.insert(0, str(DATA.parent / "tests"))
    from test_protocol import bound_excess

    from setsynth.runtime.team import Team
    orig = Team.pair_constants

    def own_delta(self, uid, ids):
        delta, radius, groups = orig(self, uid, ids)
        me = self.kind(uid).delta
        return np.full_like(delta, me), radius, [(sh, me, sel) for sh, _, sel in groups]
    monkeypatch.setattr(Team, "pair_constants", own_delta)
    _, bad = _fly(mixed, tmp_path, seed=1, steps=250, delay=2, drop=0.3)
    assert bound_excess(bad) > 1e-3


def test_start_pairs_are_checked_with_each_pairs_tubes(mixed):
    """(A3) per pair: UAVs 4 and 5 side by side 2 m apart are fine as light UAVs (tubes 1.2 m
    wide: 0.8 m apart) and refused as heavy ones (1.6 m wide: 0.4 m < alpha_min)."""
    import dataclasses

    from setsynth.runtime.assumptions import check_mission
    from setsynth.runtime.families import load_runtime_families, load_runtime_types
    from setsynth.runtime.team import Team
    sc = mixed.scenario
    start = dict(sc.team.start)
    start[5] = np.array([-6.3, -42.0])
    cors, grid, _ = load_runtime_families(mixed.path, sc)
    types = load_runtime_types(mixed.path, sc)
    light = dataclasses.replace(sc, team=dataclasses.replace(sc.team, start=start, types={}))
    check_mission(light, Team(light, cors, grid, types))
    heavy = dataclasses.replace(sc, team=dataclasses.replace(sc.team, start=start))
    with pytest.raises(ScenarioError, match="UAVs 4 and 5 start too close"):
        check_mission(heavy, Team(heavy, cors, grid, types))
