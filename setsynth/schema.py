"""JSON Schema (draft 2020-12) of the scenario YAML (``setsynth schema`` prints it).

The schema describes the structure: keys, types, required keys, signs and list lengths that do not
depend on other keys. What it cannot say — shapes that follow ``model.dim``, convexity of a region,
an entrance inside its region, a feasible start — only :func:`setsynth.scenario.validate` checks.
Everything the validator accepts, the schema accepts (``tests/test_schema.py`` checks this over
every file in ``data/`` and checks that mutations the validator rejects are rejected here too).

3-D regions and obstacles are point lists (``model.dim: 3``; the set is their convex hull). The
contract's heterogeneous teams (``types``, ``team.types``) are described and validated.

YAML allows integer mapping keys (``team.start: {1: [...]}``); JSON does not. Validate
``json_compatible(doc)``, which turns keys into strings.
"""
from __future__ import annotations

import copy

from .scenario import RELAY_MAX_DEFAULT, RELAY_MAX_LIMIT

_NUM = {"type": "number"}
_POS = {"type": "number", "exclusiveMinimum": 0}
_NONNEG = {"type": "number", "minimum": 0}

_DEFS = {
    "vector": {"type": "array", "items": _NUM, "minItems": 1, "description": "a list of finite numbers"},
    "positive_vector": {"type": "array", "items": _POS, "minItems": 1,
                        "description": "a list of numbers > 0 (one per axis)"},
    "matrix": {"type": "array", "minItems": 1, "items": {"$ref": "#/$defs/vector"},
               "description": "a matrix as a list of rows (equal lengths)"},
    "weight": {"anyOf": [{"$ref": "#/$defs/positive_vector"}, {"$ref": "#/$defs/matrix"}],
               "description": "a positive diagonal (list) or a symmetric positive definite matrix"},
    "point": {"type": "array", "items": _NUM, "minItems": 2, "maxItems": 3,
              "description": "a position: 2 entries (dim 2) or 3 (dim 3), m"},
    "state": {"type": "array", "items": _NUM, "minItems": 2,
              "description": "a state [position, velocity]: 2 dim entries (m, m/s)"},
    "vertex_list": {"type": "array", "minItems": 3, "items": {"$ref": "#/$defs/point"},
                    "description": "a convex set as the convex hull of its points: in 2-D the polygon's vertices "
                                   "in order (at least 3); in 3-D at least 4 points"},
    "model": {
        "type": "object", "additionalProperties": False, "required": ["Ts"],
        "description": "x+ = A x + B u; the state is [position, velocity]",
        "properties": {
            "kind": {"enum": ["double_integrator", "linear"],
                     "description": "double_integrator (A, B computed from Ts and dim) or linear (A, B given); "
                                    "default: linear when A is given"},
            "dim": {"type": "integer", "minimum": 1, "default": 2,
                    "description": "position dimension (2 or 3); the state has 2 dim entries"},
            "Ts": {**_POS, "description": "sampling time, s"},
            "A": {"$ref": "#/$defs/matrix", "description": "state matrix, 2 dim × 2 dim (kind linear)"},
            "B": {"$ref": "#/$defs/matrix", "description": "input matrix, 2 dim × m (kind linear)"},
        },
        "dependentRequired": {"A": ["B"], "B": ["A"]},
        "allOf": [
            {"if": {"required": ["kind"], "properties": {"kind": {"const": "linear"}}},
             "then": {"required": ["A", "B"]}},
            {"if": {"required": ["kind"], "properties": {"kind": {"const": "double_integrator"}}},
             "then": {"not": {"anyOf": [{"required": ["A"]}, {"required": ["B"]}]}}},
        ],
    },
    "input_velocity": {
        "type": "object", "additionalProperties": False,
        "properties": {
            "input_box": {"$ref": "#/$defs/positive_vector", "description": "|u_k| <= input_box_k (m entries)"},
            "velocity_box": {"$ref": "#/$defs/positive_vector", "description": "|v_k| <= velocity_box_k, m/s"},
        },
    },
    "disturbance": {
        "type": "object", "additionalProperties": False, "required": ["box"],
        "description": "d enters as Bd d, |d_k| <= box_k",
        "properties": {
            "Bd": {"anyOf": [{"const": "input"}, {"$ref": "#/$defs/matrix"}], "default": "input",
                   "description": "'input' (Bd = B) or a 2 dim × q matrix"},
            "box": {"type": "array", "items": _NONNEG, "minItems": 1, "description": "q entries >= 0"},
        },
    },
    "corridor": {
        "type": "object", "additionalProperties": False, "required": ["entrance", "exit", "region"],
        "properties": {
            "name": {"type": "string", "pattern": "^[A-Za-z_][A-Za-z0-9_]*$",
                     "description": "a unique identifier (default C1, C2, …)"},
            "entrance": {"$ref": "#/$defs/state", "description": "x_in, inside the region"},
            "exit": {"$ref": "#/$defs/state", "description": "x_fin, inside the region, zero velocity"},
            "R_in": {**_POS, "default": 1.0, "description": "entrance ball radius, m"},
            "R_fin": {**_POS, "default": 1.0, "description": "exit ball radius, m"},
            "region": {"$ref": "#/$defs/vertex_list", "description": "O_free, a convex set (position space)"},
            "max_sets": {"type": "integer", "minimum": 1, "default": 60, "description": "largest N"},
            "max_facets": {"type": "integer", "minimum": 4,
                           "description": "bound on the facets of every T_j (at least 2 n; default: 64, or the "
                                          "facets of T_0 when it has more; docs/method.md §1.1)"},
            "synthesis": {"enum": ["auto", "frame", "exact"], "default": "auto",
                          "description": "frame: per-axis in the corridor's frame (double integrators); exact: "
                                         "the exact recursion; auto: frame when the model allows it"},
        },
    },
}

_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "urn:setsynth:scenario:1",
    "title": "setsynth scenario",
    "description": "A mission of a UAV team through corridors (CONTRACT.md, 'Scenario YAML'). A file without "
                   "team is a corridor file (setsynth build only).",
    "type": "object",
    "additionalProperties": False,
    "required": ["model", "constraints", "disturbance", "terminal", "corridors"],
    "properties": {
        "name": {"type": "string", "minLength": 1, "description": "default: the file name"},
        "model": {"$ref": "#/$defs/model"},
        "constraints": {
            "type": "object", "additionalProperties": False, "required": ["input_box", "velocity_box", "arena"],
            "properties": {
                "input_box": {"$ref": "#/$defs/positive_vector", "description": "|u_k| <= input_box_k"},
                "velocity_box": {"$ref": "#/$defs/positive_vector", "description": "|v_k| <= velocity_box_k, m/s"},
                "arena": {"type": "object", "additionalProperties": False, "required": ["lower", "upper"],
                          "description": "position box, m (upper > lower)",
                          "properties": {"lower": {"$ref": "#/$defs/point"}, "upper": {"$ref": "#/$defs/point"}}},
            },
        },
        "disturbance": {"$ref": "#/$defs/disturbance"},
        "terminal": {
            "type": "object", "additionalProperties": False,
            "properties": {
                "kind": {"enum": ["max_rpi", "min_rpi"], "default": "max_rpi"},
                "Q": {"$ref": "#/$defs/weight", "description": "LQR state weight (default I)"},
                "R": {"$ref": "#/$defs/weight", "description": "LQR input weight (default 10 I)"},
                "epsilon": {**_POS, "default": 0.05, "description": "min_rpi accuracy"},
            },
        },
        "corridors": {"type": "array", "minItems": 1, "items": {"$ref": "#/$defs/corridor"}},
        "obstacles": {"type": ["array", "null"], "items": {"$ref": "#/$defs/vertex_list"},
                      "description": "convex obstacles (vertex lists)"},
        "team": {
            "type": ["object", "null"], "additionalProperties": False, "required": ["levels", "start", "goal"],
            "properties": {
                "levels": {"type": "array", "minItems": 1,
                           "items": {"type": "array", "minItems": 1, "items": {"type": "integer", "minimum": 1}},
                           "description": "grid levels of UAV ids 1..L, each once; the first level is the leader"},
                "start": {"type": "object", "minProperties": 1, "propertyNames": {"pattern": "^[1-9][0-9]*$"},
                          "additionalProperties": {"type": "array", "items": _NUM, "minItems": 2},
                          "description": "UAV id -> start position (dim entries) or state (2 dim entries)"},
                "goal": {"$ref": "#/$defs/state", "description": "the leader's target state"},
                "spacing": {**_POS, "default": 2.0, "description": "grid slot offset scale, m"},
                "types": {"type": "object", "propertyNames": {"pattern": "^[1-9][0-9]*$"},
                          "additionalProperties": {"type": "string"},
                          "description": "UAV id -> a name in types (heterogeneous teams); others use the "
                                         "top-level model"},
            },
        },
        "types": {
            "type": "object", "minProperties": 1, "propertyNames": {"pattern": "^[A-Za-z_][A-Za-z0-9_]*$"},
            "description": "heterogeneous teams: per type (an identifier), the model, boxes and disturbance "
                           "that differ from the top level (each key optional; the model must have the top "
                           "level's dim, Ts and input dimension)",
            "additionalProperties": {
                "type": ["object", "null"], "additionalProperties": False,
                "properties": {"model": {"$ref": "#/$defs/model"}, "constraints": {"$ref": "#/$defs/input_velocity"},
                               "disturbance": {
                                   "type": ["object", "null"], "additionalProperties": False,
                                   "description": "default: the top level's (Bd: input means the type's B)",
                                   "properties": {"Bd": {"anyOf": [{"const": "input"}, {"$ref": "#/$defs/matrix"}]},
                                                  "box": {"type": "array", "items": _NONNEG, "minItems": 1}}},
                               "grid": {"type": ["object", "null"], "additionalProperties": False,
                                        "description": "the type's grid governor (default: the top level's)",
                                        "properties": {"Q": {"$ref": "#/$defs/weight"},
                                                       "R": {"$ref": "#/$defs/weight"},
                                                       "position_box": {"$ref": "#/$defs/positive_vector"}}}},
            },
        },
        "coordination": {
            "type": ["object", "null"], "additionalProperties": False,
            "properties": {
                "alpha_min": {**_POS, "default": 0.5, "description": "minimum pairwise distance, m"},
                "alpha_max": {**_POS, "default": 30.0, "description": "maximum platoon link distance, m (> alpha_min)"},
                "comm_radius": {**_POS, "description": "communication radius, m (the older spelling of "
                                                       "communication.radius; give one of them)"},
            },
        },
        "perception": {"type": ["object", "null"], "additionalProperties": False,
                       "properties": {"radius": {**_POS, "default": 6.5, "description": "m"}}},
        "communication": {
            "type": ["object", "null"], "additionalProperties": False,
            "properties": {
                "radius": {**_POS, "description": "m, default 2 perception.radius"},
                "max_delay": {"type": "integer", "minimum": 0, "default": 0,
                              "description": "delay bound, steps, the formation spacing and queue are sized for "
                                             "(safety holds for any delay; docs/method.md section 7)"},
                "reference_step": {**_POS, "description": "m per step: motion bound of committed references "
                                                          "(default 0.95 Ts times Xi0's speed)"},
                "relay_radius": {**_POS, "description": "m: references relayed within this radius "
                                                        "(default 2 radius)"},
                "relay_age": {"type": "integer", "minimum": 1, "default": 20,
                              "description": "steps: oldest reference relayed"},
                "relay_max": {"type": "integer", "minimum": 1, "maximum": RELAY_MAX_LIMIT, "default": RELAY_MAX_DEFAULT,
                              "description": "references relayed per message at most (a window rotating "
                                             "over the eligible ones)"},
            },
        },
        "simulation": {"type": ["object", "null"], "additionalProperties": False,
                       "properties": {"steps": {"type": "integer", "minimum": 1, "default": 800},
                                      "seed": {"type": "integer", "minimum": 0, "default": 0}}},
        "grid": {
            "type": ["object", "null"], "additionalProperties": False,
            "description": "the grid command governor",
            "properties": {
                "Q": {"$ref": "#/$defs/weight", "description": "default I"},
                "R": {"$ref": "#/$defs/weight", "description": "default I"},
                "position_box": {"$ref": "#/$defs/positive_vector",
                                 "description": "position extent of the moving terminal set, m (default 0.6)"},
            },
        },
    },
    "$defs": _DEFS,
}


def scenario_schema() -> dict:
    """The JSON Schema of the scenario YAML (a fresh copy).

    Returns
    -------
    dict
        JSON Schema, draft 2020-12.

    Examples
    --------
    >>> s = scenario_schema()
    >>> sorted(s["required"])
    ['constraints', 'corridors', 'disturbance', 'model', 'terminal']
    """
    return copy.deepcopy(_SCHEMA)


def json_compatible(doc):
    """A parsed YAML document as JSON data: mapping keys as strings, sequences as lists.

    Parameters
    ----------
    doc : object
        As returned by a YAML loader.

    Returns
    -------
    object
    """
    if isinstance(doc, dict):
        return {str(k): json_compatible(v) for k, v in doc.items()}
    if isinstance(doc, (list, tuple)):
        return [json_compatible(v) for v in doc]
    return doc
