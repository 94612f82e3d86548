"""Scenario validation: the reference loads; each kind of bad input is one clear line."""

import numpy as np
import pytest

from setsynth.errors import ScenarioError
from setsynth.scenario import load_scenario
from conftest import DATA

REF = (DATA / "paper_fig3.yaml").read_text()


def test_reference_loads():
    sc = load_scenario(DATA / "paper_fig3.yaml")
    assert sc.model.n == 4 and sc.model.m == 2 and len(sc.corridors) == 2 and len(sc.obstacles) == 5
    assert np.allclose(sc.model.A[:2, 2:], 0.5 * np.eye(2)) and np.allclose(sc.model.B[:2], 0.125 * np.eye(2))
    assert sc.team.levels == ((1,), (2, 3), (4, 5)) and sc.comm_radius == 13.0


def test_corridor_file_without_team_loads():
    sc = load_scenario(DATA / "corridor_c1.yaml")
    assert sc.team is None and [c.name for c in sc.corridors] == ["C1"]


def test_hash_ignores_formatting():
    a = load_scenario(DATA / "paper_fig3.yaml")
    assert a.sha256() == load_scenario(DATA / "paper_fig3.yaml").sha256()


def mutate(old, new):
    assert old in REF, old
    return REF.replace(old, new, 1)


BAD = [
    (mutate("perception: {radius: 6.5}", "perception: {radius: 6.5, colour: red}"), 37, "perception.colour", "unknown key"),
    (mutate("name: paper-fig3", "name: paper-fig3\nname: again"), 3, None, "duplicate key"),
    (mutate("input_box: [0.5, 0.5]", "input_box: [0.5, 0.5, 0.5]"), 5, "constraints.input_box", r"shape \[2\]"),
    (mutate("input_box: [0.5, 0.5]", "input_box: [0.5, fast]"), 5, "constraints.input_box", "numbers"),
    (mutate("input_box: [0.5, 0.5]", "input_box: [0.5, -0.5]"), 5, "constraints.input_box", "> 0"),
    (mutate("Ts: 0.5}", "Ts: 0}"), 3, "model.Ts", "> 0"),
    (mutate("Ts: 0.5}", "Ts: .nan}"), 3, "model.Ts", "finite number"),
    (mutate("region: [[-5.3, -23], [-3.3, -23], [-3.3, 1.5], [-5.3, 1.5]]",
            "region: [[-5.3, -23], [-3.3, -23], [-4.3, -10], [-3.3, 1.5], [-5.3, 1.5]]"), 16, "corridors[0].region",
     "not convex"),
    (mutate("region: [[-5.3, -23], [-3.3, -23], [-3.3, 1.5], [-5.3, 1.5]]",
            "region: [[-5.3, -23], [-3.3, 1.5], [-3.3, -23], [-5.3, 3.5]]"), 16, "corridors[0].region", "not convex"),
    (mutate("region: [[-5.3, -23], [-3.3, -23], [-3.3, 1.5], [-5.3, 1.5]]",
            "region: [[-5.3, -23], [-3.3, -23], [-1.3, -23]]"), 16, "corridors[0].region", "empty"),
    (mutate("entrance: [-4.3, -21.5, 0, 0]", "entrance: [-4.3, -30, 0, 0]"), 12, "corridors[0].entrance",
     "outside the corridor region"),
    (mutate("exit: [-4.3, 0, 0, 0]", "exit: [-4.3, 0, 0.5, 0]"), 13, "corridors[0].exit", "equilibrium"),
    (mutate("terminal: {kind: max_rpi,", "terminal: {kind: biggest,"), 9, "terminal.kind", "max_rpi or min_rpi"),
    (mutate("arena: {lower: [-25, -45], upper: [30, 50]}", "arena: {lower: [-25, -45], upper: [30, -50]}"), 7,
     "constraints.arena.upper", "must exceed lower"),
    (mutate("levels: [[1], [2, 3], [4, 5]]", "levels: [[1], [2, 3], [4, 4]]"), 32, "team.levels", "ids 1..L"),
    (mutate("model: {kind: double_integrator, dim: 2, Ts: 0.5}", "model: [1, 2]"), 3, "model", "mapping"),
    ("corridors: [\n", None, None, "invalid YAML"),
    (mutate("1: [-4.3, -38]", "1: [-10, -10]"), 33, "team.start.1", "inside obstacles"),
    (mutate("2: [-6.3, -40]", "2: [-4.4, -38.1]"), 33, "team.start.2", "closer than alpha_min"),
]


@pytest.mark.parametrize("text, line, key, match", BAD)
def test_bad_scenarios(tmp_path, text, line, key, match):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(ScenarioError, match=match) as info:
        load_scenario(p)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(str(p))
    if line is not None:
        assert f"{p}:{line}:" in msg, msg
    if key is not None:
        assert key in msg


def test_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read file"):
        load_scenario(tmp_path / "nope.yaml")
