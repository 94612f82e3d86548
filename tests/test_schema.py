"""The JSON Schema of the scenario YAML agrees with the validator (setsynth.scenario)."""
import copy
import json
import subprocess
import sys

import jsonschema
import pytest
from ruamel.yaml import YAML

from conftest import DATA
from setsynth.errors import ScenarioError
from setsynth.scenario import load_scenario, validate
from setsynth.schema import json_compatible, scenario_schema

SCHEMA = scenario_schema()
CHECK = jsonschema.Draft202012Validator(SCHEMA)


def load(path):
    return YAML(typ="safe", pure=True).load(path.read_text())


def schema_ok(doc) -> bool:
    return CHECK.is_valid(json_compatible(doc))


def validator_ok(doc) -> bool:
    try:
        validate(copy.deepcopy(doc))
        return True
    except ScenarioError:
        return False


def test_schema_is_a_valid_draft_2020_12_schema():
    jsonschema.Draft202012Validator.check_schema(SCHEMA)


@pytest.mark.parametrize("path", sorted(DATA.glob("*.yaml")), ids=lambda p: p.name)
def test_every_data_file_schema_agrees_with_validator(path):
    doc = load(path)
    assert schema_ok(doc) == validator_ok(doc), (path.name,
                                                 [e.message for e in CHECK.iter_errors(json_compatible(doc))])


@pytest.mark.parametrize("path", sorted(DATA.glob("*.yaml")), ids=lambda p: p.name)
def test_canonical_form_matches_schema(path):
    """The canonical form spells out every default (communication, grid, epsilon, Bd as a matrix ...)."""
    try:
        sc = load_scenario(path)
    except ScenarioError:
        pytest.skip(f"{path.name} is not a scenario file")
    errors = [e.message for e in CHECK.iter_errors(sc.to_data())]
    assert not errors, errors


def test_data_holds_scenarios_and_a_non_scenario():
    """The agreement test above is not vacuous: both verdicts occur among the data files."""
    verdicts = {validator_ok(load(p)) for p in DATA.glob("*.yaml")}
    assert verdicts == {True, False}


REF = load(DATA / "paper_fig3.yaml")


def mutated(path, value):
    """The reference with ``path`` (keys and indices) set to ``value`` (``DELETE`` removes it)."""
    doc = copy.deepcopy(REF)
    node = doc
    for k in path[:-1]:
        node = node[k]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return doc


DELETE = object()

REJECTED = [
    (("colour",), "red"),
    (("perception", "colour"), "red"),
    (("model", "Ts"), "fast"),
    (("model", "Ts"), 0),
    (("model", "A"), [[1, 0], [0, 1]]),                     # A with kind double_integrator
    (("model", "kind"), "quadrotor"),
    (("constraints", "input_box"), [0.5, -0.5]),
    (("constraints", "velocity_box"), [2.0, True]),
    (("constraints", "arena", "upper"), DELETE),
    (("disturbance", "Bd"), "output"),
    (("disturbance", "box"), [0.05, -0.05]),
    (("terminal", "kind"), "biggest"),
    (("terminal", "epsilon"), -1),
    (("corridors",), []),
    (("corridors", 0, "max_sets"), 0),
    (("corridors", 0, "max_facets"), 0),
    (("corridors", 0, "name"), "1st"),
    (("corridors", 0, "region"), DELETE),
    (("corridors", 0, "R_in"), -1.0),
    (("obstacles",), {"a": 1}),
    (("team", "levels"), [[]]),
    (("team", "start", 0), [0.0, -40.0]),                    # id 0 is not a UAV id
    (("team", "goal"), "home"),
    (("team", "spacing"), 0),
    (("coordination", "alpha_min"), "close"),
    (("communication",), {"max_delay": -1}),
    (("communication",), {"radius": 13.0, "range": 2}),
    (("simulation", "steps"), 2.5),
    (("simulation", "seed"), -3),
    (("grid",), {"position_box": [0.6, 0]}),
]


@pytest.mark.parametrize("path, value", REJECTED, ids=lambda v: str(v)[:40])
def test_what_the_validator_rejects_the_schema_rejects(path, value):
    doc = mutated(path, value)
    assert not validator_ok(doc)
    assert not schema_ok(doc)


ACCEPTED = [
    (("communication",), {"radius": 13.0, "max_delay": 2}),
    (("obstacles",), None),
    (("coordination",), None),
    (("grid",), {"Q": [1, 1, 1, 1], "R": [[1, 0], [0, 1]], "position_box": [0.5, 0.5]}),
    (("terminal",), {"kind": "min_rpi", "epsilon": 0.1}),
    (("disturbance", "Bd"), [[0.125, 0], [0, 0.125], [0.5, 0], [0, 0.5]]),
    (("team", "start", 1), [-4.3, -38, 0, 0]),
    (("corridors", 0, "name"), DELETE),
]


@pytest.mark.parametrize("path, value", ACCEPTED, ids=lambda v: str(v)[:40])
def test_what_the_validator_accepts_the_schema_accepts(path, value):
    doc = mutated(path, value)
    assert validator_ok(doc)
    assert schema_ok(doc)


def test_linear_model_needs_both_matrices_in_both():
    base = load(DATA / "corridor_c1.yaml")
    lin = copy.deepcopy(base)
    lin["model"] = {"kind": "linear", "dim": 2, "Ts": 0.5,
                    "A": [[1, 0, 0.5, 0], [0, 1, 0, 0.5], [0, 0, 1, 0], [0, 0, 0, 1]],
                    "B": [[0.125, 0], [0, 0.125], [0.5, 0], [0, 0.5]]}
    assert validator_ok(lin) and schema_ok(lin)
    del lin["model"]["B"]
    assert not validator_ok(lin) and not schema_ok(lin)


HET = {"heavy": {"constraints": {"input_box": [0.3, 0.3]}, "disturbance": {"box": [0.08, 0.08]}}}
HET_REJECTED = [
    (("types",), {}),                                                  # empty
    (("types",), {"1heavy": {}}),                                      # not an identifier
    (("types", "heavy", "mass"), 2.0),                                 # unknown key
    (("types", "heavy", "constraints", "arena"), {"lower": [0, 0], "upper": [1, 1]}),   # arena is shared
    (("types", "heavy", "constraints", "input_box"), [0.3, -0.3]),
    (("types", "heavy", "disturbance", "box"), [0.08, -0.08]),
    (("types", "heavy", "disturbance", "Bd"), "output"),
    (("types", "heavy", "model"), {"kind": "double_integrator"}),      # Ts missing
    (("team", "types"), {0: "heavy"}),                                 # not a UAV id
]


@pytest.mark.parametrize("path, value", HET_REJECTED, ids=lambda v: str(v)[:40])
def test_bad_types_are_rejected_by_both(path, value):
    doc = copy.deepcopy(REF)
    doc["types"] = copy.deepcopy(HET)
    doc["team"]["types"] = {2: "heavy", 3: "heavy"}
    assert validator_ok(doc) and schema_ok(doc)
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    assert not validator_ok(doc)
    assert not schema_ok(doc)


def test_contract_extensions_the_validator_does_not_take_yet():
    """The schema describes the contract's heterogeneous teams and 3-D point-list regions; the
    validator rejected both until the engine supported them. Both are accepted now."""
    het = copy.deepcopy(REF)
    het["types"] = copy.deepcopy(HET)
    het["team"]["types"] = {2: "heavy", 3: "heavy"}
    assert schema_ok(het) and validator_ok(het)
    d3 = load(DATA / "corridor_c1.yaml")
    d3["model"]["dim"] = 3
    d3["constraints"] = {"input_box": [0.5] * 3, "velocity_box": [2.0] * 3,
                         "arena": {"lower": [-25, -45, 0], "upper": [30, 50, 20]}}
    d3["disturbance"]["box"] = [0.05] * 3
    c = d3["corridors"][0]
    c["entrance"], c["exit"] = [-4.3, -21.5, 5, 0, 0, 0], [-4.3, 0, 5, 0, 0, 0]
    c["region"] = [[x, y, z] for x in (-5.3, -3.3) for y in (-23, 1.5) for z in (3, 7)]
    d3["terminal"] = {"kind": "max_rpi"}
    assert schema_ok(d3), [e.message for e in CHECK.iter_errors(json_compatible(d3))]
    assert validator_ok(d3)


def test_cli_schema_prints_the_schema():
    r = subprocess.run([sys.executable, "-m", "setsynth.cli.main", "schema"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stderr == ""
    assert json.loads(r.stdout) == SCHEMA
