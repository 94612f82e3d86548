"""`setsynth build`: the reference families, their certificates, the cache, and bad input."""
import json

import h5py
import numpy as np
import pytest

import independent
from conftest import DATA
from setsynth.pipeline import build, family_data
from setsynth.certify import certify_family
from setsynth.errors import ScenarioError
from setsynth.sets import Ellipsoid, Polytope


def test_reference_families_certified_and_cover_entrances(reference):
    for name, cf in reference.corridors.items():
        c = cf.certificate
        assert c.passed and c.max_residual < 1e-6, (name, c.details)
        assert cf.family.stop_reason == "covered"
        N = len(cf.sets) - 1
        assert cf.family.index_of(cf.entrance) == N           # covered at the last set, not before
        assert cf.family.index_of(cf.exit) == 0
    # our counts (the paper reports 20 and 25; METHOD §4 expects about 21 for C1)
    assert len(reference["C1"].sets) - 1 == 21
    assert len(reference["C2"].sets) - 1 == 20


@pytest.mark.parametrize("corridor", ["C1", "C2"])
def test_independent_sampling_oracle(reference, corridor):
    fam = independent.load(reference.path, corridor)
    worst = independent.check(fam, k=40)
    assert all(v <= 1e-7 for v in worst.values()), worst


def test_families_file_layout(reference):
    with h5py.File(reference.path, "r") as f:
        assert f.attrs["schema"] == "setsynth.families" and f.attrs["schema_version"] == 1
        for key in ("setsynth_version", "scenario_sha256", "created"):
            assert key in f.attrs
        assert "paper-fig3" in f["scenario"][()].decode()
        for k in ("model/A", "model/B", "model/Bd", "model/X/A", "model/U/b", "model/D/A"):
            assert k in f
        g = f["corridors/C1"]
        for a in ("entrance", "exit", "R_in", "R_fin", "stop_reason"):
            assert a in g.attrs
        assert g.attrs["stop_reason"] in ("covered", "saturated", "max_sets")
        assert {"region", "Xc", "chain", "coordination"} <= set(g)
        assert sorted(g["chain"], key=int) == ["1", "2", "3", "4", "5"]
        assert g["chain"].get("3", getlink=True).path == "/corridors/C1/chain/1"
        k1 = g["chain/1"]
        assert k1["F"].shape == (2, 4)
        names = sorted(k1["sets"])
        assert names[0] == "00" and names[-1] == "21"
        assert {"n_facets", "chebyshev_radius"} <= set(k1["sets/00"].attrs)
        assert k1["ellipsoids/center"].shape == (22, 4) and k1["ellipsoids/shape"].shape == (22, 4, 4)
        cert = k1["certificates"].attrs
        for a in ("rpi", "inside_Xc", "one_step", "nested", "ellipsoid_inside", "max_residual", "exact"):
            assert a in cert
        assert g["coordination"].attrs["gap"] > g["coordination"].attrs["alpha_min"]


# ------------------------------------------------------------------ the certificates can fail
def _data(reference, name="C1"):
    cf = reference[name]
    return cf, family_data(reference.scenario, cf.Xc, cf.F, cf.exit, cf.sets, cf.ellipsoids)


def test_certificate_rejects_an_inflated_set(reference):
    cf, d = _data(reference)
    H, h = d.sets[8]
    d.sets[8] = (H, h + 0.05)                 # T_8 grown outwards: some vertex can no longer make it
    c = certify_family(d)
    assert not c.one_step and "one_step" in c.failures


def test_certificate_rejects_a_non_invariant_terminal_set(reference):
    cf, d = _data(reference)
    H, h = d.sets[0]
    d.sets[0] = (H, h + 0.2)
    assert not certify_family(d).rpi


def test_certificate_rejects_a_broken_nesting_and_a_fat_ellipsoid(reference):
    cf, d = _data(reference)
    H, h = d.sets[3]
    d.sets[3] = (H, h - 0.3)                  # T_3 shrunk: T_2 no longer inside
    c = certify_family(d)
    assert not c.nested
    cf, d = _data(reference)
    d.shapes = d.shapes * 1.1
    assert not certify_family(d).ellipsoid_inside


def _textbook_family(r1):
    """data/textbook_integrator.yaml by hand: x+ = x + u + w, |u_i| <= 1, |w_i| <= 0.1, |x_i| <= 10,
    F = −0.618 I, T_0 = {|x_i| <= φ} (φ = 1.618), and a second set T_1 = {|x_i| <= r1}. The exact
    one-step set is r1 = φ + 1 − 0.1: from |x_i| = r1 the best input lands at r1 − 1, which must lie
    in T_0 ⊖ W = {|x_i| <= φ − 0.1}."""
    from setsynth.certify import FamilyData
    phi = (1 + 5 ** 0.5) / 2
    F = -phi / (1 + phi) * np.eye(2)
    I = np.eye(2)
    E = np.vstack([I, -I])
    radii = [phi, r1]
    return FamilyData(A=I, B=I, Bd=I, d_box=np.full(2, 0.1), u_box=np.ones(2), Xc=(E, np.full(4, 10.0)), F=F,
                      exit=np.zeros(2), sets=[(E, np.full(4, r)) for r in radii], centers=np.zeros((2, 2)),
                      shapes=np.array([r ** 2 * I for r in radii])), phi


def test_one_step_certificate_is_against_the_tightened_target():
    """T_1 = φ + 0.95 reaches T_0 but not T_0 ⊖ B_d D: the one-step certificate must fail, by the
    hand-derived margin 0.05; the exact one-step set (φ + 0.9) passes."""
    d, phi = _textbook_family((1 + 5 ** 0.5) / 2 + 0.95)
    c = certify_family(d)
    assert c.rpi and c.nested and c.inside_Xc and c.ellipsoid_inside
    assert not c.one_step and np.isclose(c.details["one_step"], 0.05, atol=1e-9)
    d, phi = _textbook_family(phi + 0.9)
    c = certify_family(d)
    assert c.passed and abs(c.details["one_step"]) <= 1e-9


# ------------------------------------------------------------------ API, cache
def test_python_api_and_cache(tmp_path):
    a = build(DATA / "corridor_c1.yaml", progress=None)
    assert not a.cache_hit and a.path.parent == tmp_path / "cache"
    b = build(DATA / "corridor_c1.yaml", progress=None)
    assert b.cache_hit and b.path == a.path
    assert isinstance(b["C1"].sets[0], Polytope) and isinstance(b["C1"].ellipsoids[0], Ellipsoid)
    assert len(b["C1"].sets) == len(a["C1"].sets)
    for Ta, Tb in zip(a["C1"].sets, b["C1"].sets):
        assert np.array_equal(Ta.A, Tb.A) and np.array_equal(Ta.b, Tb.b)
    c = build(DATA / "corridor_c1.yaml", force=True, progress=None)
    assert not c.cache_hit


@pytest.mark.parametrize("damage", ["garbage", pytest.param("foreign", marks=pytest.mark.slow),
                                    pytest.param("truncated", marks=pytest.mark.slow),
                                    pytest.param("tampered", marks=pytest.mark.slow)])
def test_corrupt_cache_is_rebuilt(tmp_path, damage):
    a = build(DATA / "corridor_c1.yaml", progress=None)
    if damage == "garbage":
        a.path.write_bytes(b"not hdf5 at all")
    elif damage == "foreign":
        with h5py.File(a.path, "w") as f:
            f.attrs["schema"] = "somebody.else"
    elif damage == "truncated":
        data = a.path.read_bytes()
        a.path.write_bytes(data[: len(data) // 2])
    else:
        with h5py.File(a.path, "a") as f:
            f["corridors/C1/chain/1/certificates"].attrs["one_step"] = False
    b = build(DATA / "corridor_c1.yaml", progress=None)
    assert not b.cache_hit and b["C1"].certificate.passed
    assert build(DATA / "corridor_c1.yaml", progress=None).cache_hit


def test_exact_recheck_on_a_short_corridor(tmp_path):
    text = (DATA / "corridor_c1.yaml").read_text().replace("entrance: [-4.3, -21.5, 0, 0]", "entrance: [-4.3, -6, 0, 0]")
    p = tmp_path / "short.yaml"
    p.write_text(text)
    fams = build(p, tmp_path / "short.h5", exact=True, progress=None)
    c = fams["C1"].certificate
    assert c.exact and c.details["exact_one_step"] <= 1e-9 and c.details["exact_nested"] <= 1e-9
    with h5py.File(tmp_path / "short.h5", "r") as f:
        assert bool(f["corridors/C1/chain/1/certificates"].attrs["exact"])


def test_rotated_corridor_exact_recursion_certified_and_minimal(tmp_path):
    p = tmp_path / "exact.yaml"
    p.write_text((DATA / "corridor_rot45.yaml").read_text().replace("max_sets: 60", "max_sets: 60\n    synthesis: exact\n"
                                                                   "    max_facets: 4000"))
    fams = build(p, tmp_path / "r.h5", progress=None)
    cf = fams["R45"]
    assert cf.certificate.passed and cf.family.stop_reason == "covered" and cf.frame is None
    from scipy.optimize import linprog
    T = cf.sets[-1]
    assert T.n_facets > 100                       # facet growth is real in the exact rotated recursion ...
    rng = np.random.default_rng(0)
    for i in rng.choice(T.n_facets, 25, replace=False):   # ... and every stored row is a facet
        rest = np.delete(np.arange(T.n_facets), i)
        r = linprog(-T.A[i], A_ub=T.A[rest], b_ub=T.b[rest], bounds=(None, None), method="highs")
        assert -r.fun > T.b[i] + 1e-9


@pytest.mark.slow
def test_min_rpi_terminal(tmp_path):
    text = (DATA / "corridor_c1.yaml").read_text().replace("kind: max_rpi", "kind: min_rpi, epsilon: 0.05")
    text = text.replace("entrance: [-4.3, -21.5, 0, 0]", "entrance: [-4.3, -8, 0, 0]")
    p = tmp_path / "minrpi.yaml"
    p.write_text(text)
    fams = build(p, tmp_path / "m.h5", progress=None)
    cf = fams["C1"]
    assert cf.certificate.passed and cf.terminal_info["kind"] == "min_rpi"
    ref = build(DATA / "corridor_c1.yaml", tmp_path / "ref.h5", progress=None)
    from setsynth.geometry import volume
    assert volume(cf.sets[0]) < volume(ref["C1"].sets[0])   # the minimal RPI set is the smaller one


def test_disturbance_too_large_is_a_scenario_error(tmp_path):
    p = tmp_path / "gusty.yaml"
    p.write_text((DATA / "corridor_c1.yaml").read_text().replace("box: [0.05, 0.05]", "box: [0.6, 0.6]"))
    with pytest.raises(ScenarioError, match=r"disturbance.box: .*terminal set .* is empty"):
        build(p, tmp_path / "x.h5", progress=None)
    assert list(tmp_path.glob("*.h5")) == [] and list(tmp_path.glob(".*tmp")) == []


# ------------------------------------------------------------------ the families file reads without the docs
def _walk(f):
    out = []
    f.visititems(lambda name, obj: out.append((name, obj)))
    return out


def test_every_dataset_is_self_described_and_no_attribute_is_json(reference):
    with h5py.File(reference.path, "r") as f:
        items = _walk(f)
        assert len(items) > 100
        for name, obj in items:
            if isinstance(obj, h5py.Dataset):
                assert {"description", "units"} <= set(obj.attrs) or name == "scenario", name
            for k, v in obj.attrs.items():
                if isinstance(v, (str, bytes)):
                    t = v.decode() if isinstance(v, bytes) else v
                    assert not (t.strip()[:1] in "{[" and t.strip()), (name, k, t[:40])
        g = f["corridors/C1"]
        assert g["terminal"].attrs["k_star"] >= 0 and g["timings"].attrs["units"] == "s"
        cert = g["chain/1/certificates"].attrs
        assert isinstance(cert["residual_one_step"], float) and cert["residual_one_step"] <= 1e-6
        assert f.attrs["offline_sha256"] == reference.scenario.offline_sha256()


def test_old_attribute_forms_are_still_read(reference, tmp_path):
    """Files of earlier versions: JSON @terminal, @timings_s, @residuals and no @offline_sha256."""
    import shutil
    from setsynth.store import read_families
    old = tmp_path / "old.h5"
    shutil.copy(reference.path, old)
    with h5py.File(old, "a") as f:
        del f.attrs["offline_sha256"]
        for name in ("C1", "C2"):
            g = f[f"corridors/{name}"]
            g.attrs["terminal"] = json.dumps({k: (v.item() if hasattr(v, "item") else v)
                                              for k, v in g["terminal"].attrs.items() if k != "description"})
            g.attrs["timings_s"] = json.dumps({"families": 1.5})
            del g["terminal"], g["timings"]
            ca = g["chain/1/certificates"].attrs
            res = {k[len("residual_"):]: float(v) for k, v in ca.items() if k.startswith("residual_")}
            for k in list(ca):
                if k.startswith("residual_"):
                    del ca[k]
            ca["residuals"] = json.dumps(res)
    fams = read_families(old)
    new = read_families(reference.path)
    for name in ("C1", "C2"):
        assert fams[name].terminal_info == new[name].terminal_info
        assert fams[name].timings == {"families": 1.5}
        assert fams[name].certificate.details == new[name].certificate.details


def test_cache_is_kept_when_only_run_keys_change(tmp_path):
    a = build(DATA / "corridor_c1.yaml", progress=None)
    text = (DATA / "corridor_c1.yaml").read_text()
    p = tmp_path / "other_run.yaml"
    p.write_text(text.replace("name: corridor-c1", "name: renamed") + "simulation: {steps: 10, seed: 5}\nperception: {radius: 5}\n")
    b = build(p, progress=None)
    assert b.cache_hit and b.path == a.path and b.scenario.seed == 5 and b.scenario.name == "renamed"
    p.write_text(text.replace("box: [0.05, 0.05]", "box: [0.04, 0.05]"))
    c = build(p, progress=None)
    assert not c.cache_hit and c.path != a.path


def test_import_graph_has_no_pipeline_store_cycle():
    import ast
    from pathlib import Path
    import setsynth
    root = Path(setsynth.__file__).parent

    def imports(mod):
        tree = ast.parse((root / f"{mod}.py").read_text())
        return {n.module.lstrip(".") for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}

    assert "pipeline" not in imports("store") and "store" not in imports("family_types")
    assert "pipeline" not in imports("family_types")
