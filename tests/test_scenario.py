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


def _reformatted(text):
    """The same content written differently: block style, no comments, keys in another order,
    integers written as floats, the disturbance's ``Bd: input`` spelt out as the matrix B."""
    from ruamel.yaml import YAML
    doc = YAML(typ="safe", pure=True).load(text)

    def floats(v, key=None):
        if isinstance(v, dict):
            return {k: floats(x, k) for k, x in reversed(list(v.items()))}
        if isinstance(v, list):
            return [floats(x) for x in v]
        integer_keys = ("dim", "max_sets")
        return float(v) if isinstance(v, int) and not isinstance(v, bool) and key not in integer_keys else v

    team, sim = doc.pop("team"), doc.pop("simulation")
    out = floats(doc)
    out["team"] = {**team, "spacing": float(team["spacing"])}      # ids and levels stay integers
    out["simulation"] = sim
    out["disturbance"]["Bd"] = [[0.125, 0], [0, 0.125], [0.5, 0], [0, 0.5]]
    out["perception"] = {"radius": 6.5}
    y = YAML(typ="safe", pure=True)
    y.default_flow_style = False
    import io
    buf = io.StringIO()
    y.dump(out, buf)
    return buf.getvalue()


def test_hash_ignores_formatting(tmp_path):
    other = tmp_path / "reformatted.yaml"
    other.write_text(_reformatted(REF))
    assert other.read_text() != REF and "#" not in other.read_text() and "{" not in other.read_text()
    a, b = load_scenario(DATA / "paper_fig3.yaml"), load_scenario(other)
    assert a.sha256() == b.sha256() and a.offline_sha256() == b.offline_sha256()
    # ... and a change of content is seen
    changed = tmp_path / "changed.yaml"
    changed.write_text(_reformatted(REF).replace("0.05", "0.06"))
    assert load_scenario(changed).sha256() != a.sha256()


def test_offline_hash_covers_exactly_what_families_depend_on(tmp_path):
    base = load_scenario(DATA / "paper_fig3.yaml")
    run_only = [("seed: 0}", "seed: 3}"), ("steps: 800,", "steps: 100,"), ("goal: [25, 15, 0, 0]", "goal: [24, 15, 0, 0]"),
                ("perception: {radius: 6.5}", "perception: {radius: 7}"), ("name: paper-fig3", "name: other"),
                ("spacing: 2.0", "spacing: 2.5"), ("[[17, 6.75], [30, 6.75], [30, 10], [17, 10]]",
                                                  "[[17, 6.75], [30, 6.75], [30, 11], [17, 11]]")]
    offline = [("box: [0.05, 0.05]", "box: [0.04, 0.05]"), ("R: [10, 10]", "R: [9, 10]"), ("Ts: 0.5", "Ts: 0.4"),
               ("max_sets: 60", "max_sets: 50"), ("alpha_min: 0.5", "alpha_min: 0.6"),
               ("input_box: [0.5, 0.5]", "input_box: [0.5, 0.6]")]
    for i, (old, new) in enumerate(run_only + offline):
        p = tmp_path / f"v{i}.yaml"
        p.write_text(mutate(old, new))
        sc = load_scenario(p)
        assert sc.sha256() != base.sha256(), old
        assert (sc.offline_sha256() == base.offline_sha256()) == ((old, new) in run_only), old


def test_hash_is_derived_from_the_fields():
    """The canonical data (what is hashed and stored) re-validates to the same scenario."""
    from ruamel.yaml import YAML
    from setsynth.scenario import validate
    for name in ("paper_fig3.yaml", "corridor_c1.yaml", "eastward_3levels.yaml"):
        sc = load_scenario(DATA / name)
        again = validate(YAML(typ="safe", pure=True).load(sc.canonical_yaml()))
        assert again.sha256() == sc.sha256() and again.to_data() == sc.to_data()
        assert sc.to_data()["disturbance"]["Bd"] == sc.disturbance.Bd.tolist()


def test_scenario_arrays_are_read_only():
    sc = load_scenario(DATA / "paper_fig3.yaml")
    arrays = [sc.model.A, sc.model.B, sc.disturbance.Bd, sc.disturbance.box, sc.constraints.input_box,
              sc.terminal.Q, sc.grid.position_box, sc.corridors[0].region, sc.corridors[0].entrance,
              sc.obstacles[0], sc.team.goal, sc.team.start[1]]
    for a in arrays:
        with pytest.raises(ValueError, match="read-only"):
            a[0] = 7
    h = sc.sha256()
    with pytest.raises(AttributeError):
        sc.model.Ts = 1.0
    assert sc.sha256() == h


def mutate(old, new):
    assert old in REF, old
    return REF.replace(old, new, 1)


BAD = [
    (mutate("perception: {radius: 6.5}", "perception: {radius: 6.5, colour: red}"), 37, "perception.colour", "unknown key"),
    (mutate("name: paper-fig3", "name: paper-fig3\nname: again"), 3, None, "duplicate key"),
    (mutate("input_box: [0.5, 0.5]", "input_box: [0.5, 0.5, 0.5]"), 5, "constraints.input_box", r"shape \[2\]"),
    (mutate("input_box: [0.5, 0.5]", "input_box: [0.5, fast]"), 5, "constraints.input_box",
     r"entry \[1\] = 'fast' is not a number"),
    (mutate("input_box: [0.5, 0.5]", "input_box: fast"), 5, "constraints.input_box", r"numbers of shape \[2\]"),
    (mutate("exit: [-4.3, 0, 0, 0]", "exit: [-4.3, 0, .nan, 0]"), 13, "corridors[0].exit",
     r"entry \[2\] = nan is not finite"),
    (mutate("region: [[-5.3, -23], [-3.3, -23], [-3.3, 1.5], [-5.3, 1.5]]",
            "region: [[-5.3, -23], [-3.3, -23], [-3.3, .inf], [-5.3, 1.5]]"), 16, "corridors[0].region",
     r"entry \[2\]\[1\] = inf is not finite"),
    (mutate("region: [[-5.3, -23], [-3.3, -23], [-3.3, 1.5], [-5.3, 1.5]]",
            "region: [[-5.3, -23], [-3.3, -23, 0], [-3.3, 1.5], [-5.3, 1.5]]"), 16, "corridors[0].region",
     "rows of different lengths"),
    (mutate("coordination: {alpha_min: 0.5, alpha_max: 30.0}",
            "coordination: {alpha_min: 0.5, alpha_max: 30.0, comm_radius: 10}\ncommunication: {radius: 12}"), 36,
     "coordination.comm_radius", "once"),
    (mutate("perception: {radius: 6.5}", "perception: {radius: 6.5}\ncommunication: {max_delay: -1}"), 38,
     "communication.max_delay", "integer >= 0"),
    (mutate("perception: {radius: 6.5}", "perception: {radius: 6.5}\ncommunication: {relay_max: 0}"), 38,
     "communication.relay_max", "integer >= 1"),
    (mutate("perception: {radius: 6.5}", "perception: {radius: 6.5}\ncommunication: {relay_max: 4611686018427387904}"),
     38, "communication.relay_max", "at most 1000000"),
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
    (mutate("[[17, 6.75], [30, 6.75], [30, 10], [17, 10]]", "[[17, 6.75], [30, 6.75], [30, 6.75], [30, 10], [17, 10]]"),
     30, "obstacles[4]", "vertices 1 and 2 coincide"),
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


def test_scenarios_compare_by_content(tmp_path):
    """``==`` compares the validated content (the fields hold arrays: a field-wise ``==`` raised);
    ``source`` is not content; equal scenarios hash alike."""
    import dataclasses
    a = load_scenario(DATA / "paper_fig3.yaml")
    p = tmp_path / "copy.yaml"
    p.write_text((DATA / "paper_fig3.yaml").read_text())
    b = load_scenario(p)
    assert a.source != b.source and a == b and hash(a) == hash(b) and len({a, b}) == 1
    assert a != dataclasses.replace(a, seed=a.seed + 1)
    assert a != dataclasses.replace(a, obstacles=a.obstacles[:-1])
    assert a != "paper_fig3" and not (a == None)  # noqa: E711
