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
