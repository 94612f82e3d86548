"""Scenario files: YAML in, frozen validated objects out (CONTRACT.md, "Scenario YAML").

Every error is a :class:`~setsynth.errors.ScenarioError` whose message is one
line: ``FILE:LINE: KEY: what is wrong``. Unknown and duplicate keys are errors.

The validated objects are the single source of truth: their arrays are read-only, and the
canonical plain-data form (:meth:`Scenario.to_data`, stored in families and run files) and both
hashes (:meth:`Scenario.sha256`, :meth:`Scenario.offline_sha256`) are derived from them, so a
hash always agrees with the content it names.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ScenarioError

TOP_KEYS = {"name", "model", "constraints", "disturbance", "terminal", "corridors", "obstacles", "team",
            "coordination", "perception", "communication", "simulation", "grid", "types"}
REQUIRED_TOP = {"model", "constraints", "disturbance", "terminal", "corridors"}
#: Sections of the canonical data that the corridor families and the grid terminal set depend on
#: (everything :func:`setsynth.pipeline.build` reads). The rest (team, obstacles, perception,
#: communication, simulation, name) is run-only: changing it does not invalidate a families file.
#: ``types`` (heterogeneous teams) is offline too, and is left out of the data when there are none, so
#: a file without types keeps its hash.
OFFLINE_KEYS = ("model", "constraints", "disturbance", "terminal", "corridors", "grid", "coordination", "types")


# ---------------------------------------------------------------- frozen objects
def _freeze(obj) -> None:
    """Make every ndarray field of a frozen dataclass a read-only private copy."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, np.ndarray):
            a = np.array(v, dtype=float)
            a.setflags(write=False)
            object.__setattr__(obj, f.name, a)


@dataclass(frozen=True)
class Model:
    """Plant ``x+ = A x + B u`` (state ``[position, velocity]``).

    Attributes
    ----------
    kind : {"double_integrator", "linear"}
    dim : int
        Position dimension; the state has ``n = 2 dim`` entries.
    Ts : float
        Sampling time, s.
    A : ndarray, shape (n, n), read-only
    B : ndarray, shape (n, m), read-only
    """

    kind: str
    dim: int
    Ts: float
    A: np.ndarray
    B: np.ndarray

    def __post_init__(self):
        _freeze(self)

    @property
    def n(self) -> int:
        """State dimension."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Input dimension."""
        return self.B.shape[1]


@dataclass(frozen=True)
class Constraints:
    """Boxes of the state and input.

    Attributes
    ----------
    input_box : ndarray, shape (m,)
        ``|u_k| <= input_box_k``.
    velocity_box : ndarray, shape (dim,)
        ``|v_k| <= velocity_box_k``.
    arena_lower, arena_upper : ndarray, shape (dim,)
        Position bounds.
    """

    input_box: np.ndarray
    velocity_box: np.ndarray
    arena_lower: np.ndarray
    arena_upper: np.ndarray

    def __post_init__(self):
        _freeze(self)


@dataclass(frozen=True)
class Disturbance:
    """``d`` enters as ``Bd d`` with ``|d_k| <= box_k``.

    Attributes
    ----------
    Bd : ndarray, shape (n, q)
    box : ndarray, shape (q,)
    """

    Bd: np.ndarray
    box: np.ndarray

    def __post_init__(self):
        _freeze(self)


@dataclass(frozen=True)
class Terminal:
    """Terminal set choice and LQR weights of the corridor law ``u = F (x − exit)``.

    Attributes
    ----------
    kind : {"max_rpi", "min_rpi"}
    Q : ndarray, shape (n, n)
    R : ndarray, shape (m, m)
    epsilon : float
        Accuracy of the ``min_rpi`` outer approximation.
    """

    kind: str
    Q: np.ndarray
    R: np.ndarray
    epsilon: float

    def __post_init__(self):
        _freeze(self)


@dataclass(frozen=True)
class Grid:
    """The grid command governor's terminal pair: gain K (LQR of Q, R) and Ξ_0 (max RPI of A+BK
    inside |p| <= position_box, the velocity box and K z ∈ U).

    Attributes
    ----------
    Q : ndarray, shape (n, n)
    R : ndarray, shape (m, m)
    position_box : ndarray, shape (dim,)
        m.
    """

    Q: np.ndarray
    R: np.ndarray
    position_box: np.ndarray

    def __post_init__(self):
        _freeze(self)


#: Family constructions a corridor may ask for (``corridors[].synthesis``).
SYNTHESIS = ("auto", "frame", "exact")
#: ``communication.relay_max``: its default (relayed entries per message, docs/method.md §7.8) and the
#: largest value accepted (the schema's maximum)
RELAY_MAX_DEFAULT = 16
RELAY_MAX_LIMIT = 1_000_000


@dataclass(frozen=True)
class Corridor:
    """One corridor.

    Attributes
    ----------
    name : str
    entrance, exit : ndarray, shape (n,)
        States ``x_in`` and ``x_fin`` (the exit has zero velocity).
    R_in, R_fin : float
        Radii of the entrance and exit balls, m.
    region : ndarray, shape (k, dim)
        O_free: in 2-D its vertices, counter-clockwise; in 3-D points whose convex hull it is.
    max_sets : int
    max_facets : int or None
        Bound on the facets of every ``T_j`` (docs/method.md §1.1); None (the default): 64, or the
        facets of ``T_0`` when it has more.
    synthesis : {"auto", "frame", "exact"}
        How the family is built: ``frame`` (per-axis, in the corridor's frame; models of per-axis
        form), ``exact`` (the exact recursion), ``auto`` (frame when the model allows it).
    """

    name: str
    entrance: np.ndarray
    exit: np.ndarray
    R_in: float
    R_fin: float
    region: np.ndarray
    max_sets: int
    max_facets: int | None = None
    synthesis: str = "auto"

    def __post_init__(self):
        _freeze(self)


@dataclass(frozen=True)
class Team:
    """The UAVs of a mission.

    Attributes
    ----------
    levels : tuple of tuple of int
        Grid levels, ``levels[0] == (leader,)``.
    start : dict int -> ndarray, shape (n,)
        Initial states (read-only arrays).
    goal : ndarray, shape (n,)
        The leader's target.
    spacing : float
        Grid slot offset scale, m.
    types : dict int -> str
        UAV id -> the name of its type (heterogeneous teams, :class:`UavType`); a UAV not in it
        flies the top-level model.
    """

    levels: tuple
    start: dict
    goal: np.ndarray
    spacing: float
    types: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        _freeze(self)
        start = {}
        for k, v in self.start.items():
            a = np.array(v, dtype=float)
            a.setflags(write=False)
            start[int(k)] = a
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "types", {int(k): str(v) for k, v in sorted(self.types.items())})


@dataclass(frozen=True)
class UavType:
    """One UAV type of a heterogeneous team (CONTRACT.md ``types``), every key resolved.

    Attributes
    ----------
    name : str
    model : Model
        Same ``dim``, ``Ts`` and input dimension ``m`` as the top-level model.
    constraints : Constraints
        The type's input and velocity boxes; the arena is the top level's.
    disturbance : Disturbance
        Same number ``q`` of disturbance inputs as the top level.
    grid : Grid
        The type's grid governor (extension: ``types.NAME.grid``, default the top level's): its
        ``position_box`` sizes the type's tube Ξ_0.
    """

    name: str
    model: Model
    constraints: Constraints
    disturbance: Disturbance
    grid: Grid


@dataclass(frozen=True)
class Scenario:
    """A validated scenario.

    Build it with :func:`load_scenario` or :func:`validate`. ``source`` (the file it came from) is
    not part of the content; everything else is, and :meth:`to_data` is its canonical plain form.
    """

    name: str
    model: Model
    constraints: Constraints
    disturbance: Disturbance
    terminal: Terminal
    corridors: tuple
    obstacles: tuple          # of read-only ndarray, shape (k, dim): vertices, counter-clockwise (2-D);
    #                           points whose convex hull is the obstacle (3-D)
    team: Team | None
    grid: Grid
    alpha_min: float
    alpha_max: float
    comm_radius: float
    perception_radius: float
    steps: int
    seed: int
    max_delay: int = 0
    #: the rest of ``communication`` (docs/contract-runtime.md): reference_step (m per step; None:
    #: 0.5 Ts), relay_radius (m; None: 2 × radius), relay_age (steps)
    reference_step: float | None = None
    relay_radius: float | None = None
    relay_age: int = 20
    #: heterogeneous teams: the UAV types (:class:`UavType`), sorted by name; () for none
    types: tuple = ()
    #: ``communication.relay_max``: references relayed per message at most (docs/method.md §7.8)
    relay_max: int = RELAY_MAX_DEFAULT
    source: str = dataclasses.field(default="", compare=False)

    def __post_init__(self):
        obs = []
        for o in self.obstacles:
            a = np.array(o, dtype=float)
            a.setflags(write=False)
            obs.append(a)
        object.__setattr__(self, "obstacles", tuple(obs))
        object.__setattr__(self, "corridors", tuple(self.corridors))
        object.__setattr__(self, "types", tuple(sorted(self.types, key=lambda ty: ty.name)))

    # -- heterogeneous teams
    def type_names(self) -> list:
        """Names of the UAV types, sorted ([] for a homogeneous team)."""
        return [ty.name for ty in self.types]

    def uav_type(self, name: str) -> UavType:
        """The :class:`UavType` called ``name`` (KeyError if there is none)."""
        for ty in self.types:
            if ty.name == name:
                return ty
        raise KeyError(name)

    def type_of(self, uid: int) -> str | None:
        """The type name of UAV ``uid``, None when it flies the top-level model."""
        return None if self.team is None else self.team.types.get(int(uid))

    def uav_boxes(self):
        """Every UAV's own input and velocity boxes (its type's, else the top level's).

        Returns
        -------
        ids : list of int
            Sorted UAV ids (row k is UAV ``ids[k]``).
        input_box : ndarray, shape (L, m)
        velocity_box : ndarray, shape (L, dim)
        """
        ids = sorted(self.team.start)
        cons = [self.constraints if self.type_of(u) is None else self.uav_type(self.type_of(u)).constraints
                for u in ids]
        return ids, np.array([c.input_box for c in cons]), np.array([c.velocity_box for c in cons])

    def type_view(self, name: str | None) -> Scenario:
        """The scenario as UAVs of type ``name`` see it: its model, boxes and disturbance in place of
        the top level's (everything else shared), without types. ``None``: the top level.

        The offline engine builds a type's families and grid terminal set by calling the
        unchanged single-model functions on this view.
        """
        if name is None:
            return dataclasses.replace(self, types=())
        ty = self.uav_type(name)
        return dataclasses.replace(self, model=ty.model, constraints=ty.constraints, disturbance=ty.disturbance,
                                   grid=ty.grid, types=())

    # -- equality: of the content (the fields hold arrays, which a field-by-field ``==`` cannot compare)
    def __eq__(self, other) -> bool:
        """Two scenarios are equal when their validated content is (``source`` is not content)."""
        if not isinstance(other, Scenario):
            return NotImplemented
        return self._json == other._json

    def __hash__(self) -> int:
        return hash(self._json)

    # -- canonical forms, all derived from the fields above
    def to_data(self) -> dict:
        """The canonical plain-data form (lists, numbers, strings): what is stored and hashed.

        ``validate(sc.to_data())`` gives back an equal scenario.
        """
        return json.loads(self._json)

    @functools.cached_property
    def _json(self) -> str:
        m, c, d, t, g = self.model, self.constraints, self.disturbance, self.terminal, self.grid
        data = {
            "name": self.name,
            "model": _model_data(m),
            "constraints": {"input_box": c.input_box.tolist(), "velocity_box": c.velocity_box.tolist(),
                            "arena": {"lower": c.arena_lower.tolist(), "upper": c.arena_upper.tolist()}},
            "disturbance": {"Bd": d.Bd.tolist(), "box": d.box.tolist()},
            "terminal": {"kind": t.kind, "Q": _weight_data(t.Q), "R": _weight_data(t.R), "epsilon": t.epsilon},
            "corridors": [{"name": k.name, "entrance": k.entrance.tolist(), "exit": k.exit.tolist(),
                           "R_in": k.R_in, "R_fin": k.R_fin, "region": k.region.tolist(), "max_sets": k.max_sets,
                           **({} if k.max_facets is None else {"max_facets": k.max_facets}),
                           "synthesis": k.synthesis}
                          for k in self.corridors],
            "obstacles": [o.tolist() for o in self.obstacles],
            "coordination": {"alpha_min": self.alpha_min, "alpha_max": self.alpha_max},
            "perception": {"radius": self.perception_radius},
            "communication": {"radius": self.comm_radius, "max_delay": self.max_delay, "relay_age": self.relay_age,
                              **({} if self.reference_step is None else {"reference_step": self.reference_step}),
                              **({} if self.relay_radius is None else {"relay_radius": self.relay_radius}),
                              **({} if self.relay_max == RELAY_MAX_DEFAULT else {"relay_max": self.relay_max})},
            "simulation": {"steps": self.steps, "seed": self.seed},
            "grid": {"Q": _weight_data(g.Q), "R": _weight_data(g.R), "position_box": g.position_box.tolist()},
        }
        if self.types:
            data["types"] = {ty.name: {"model": _model_data(ty.model),
                                       "constraints": {"input_box": ty.constraints.input_box.tolist(),
                                                       "velocity_box": ty.constraints.velocity_box.tolist()},
                                       "disturbance": {"Bd": ty.disturbance.Bd.tolist(),
                                                       "box": ty.disturbance.box.tolist()},
                                       "grid": {"Q": _weight_data(ty.grid.Q), "R": _weight_data(ty.grid.R),
                                                "position_box": ty.grid.position_box.tolist()}}
                             for ty in self.types}
        if self.team is not None:
            tm = self.team
            team: dict[str, Any] = {"levels": [list(lv) for lv in tm.levels],
                                    "start": {str(k): v.tolist() for k, v in sorted(tm.start.items())},
                                    "goal": tm.goal.tolist(), "spacing": tm.spacing}
            if tm.types:
                team["types"] = {str(k): v for k, v in sorted(tm.types.items())}
            data["team"] = team
        return json.dumps(data, sort_keys=True, separators=(",", ":"))

    def offline_data(self) -> dict:
        """The part of :meth:`to_data` the families depend on (the sections in ``OFFLINE_KEYS``)."""
        data = self.to_data()
        return {k: data[k] for k in OFFLINE_KEYS if k in data}

    def canonical_yaml(self) -> str:
        """:meth:`to_data` as YAML text (the ``/scenario`` dataset of families and run files)."""
        from ruamel.yaml import YAML
        y = YAML(typ="safe", pure=True)
        y.default_flow_style = None
        buf = io.StringIO()
        data = self.to_data()
        if "team" in data:      # integer UAV ids, as a user writes them
            data["team"]["start"] = {int(k): v for k, v in data["team"]["start"].items()}
            if "types" in data["team"]:
                data["team"]["types"] = {int(k): v for k, v in data["team"]["types"].items()}
        y.dump(data, buf)
        return buf.getvalue()

    def sha256(self) -> str:
        """SHA-256 (hex) of the whole validated content (not of the file's formatting)."""
        return hashlib.sha256(self._json.encode()).hexdigest()

    def offline_sha256(self) -> str:
        """SHA-256 (hex) of :meth:`offline_data`: the key of the families built for this scenario.

        Equal for two scenarios that differ only in run-only keys (team, obstacles, perception,
        communication, simulation, name).
        """
        text = json.dumps(self.offline_data(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def _model_data(m: Model) -> dict:
    return ({"kind": m.kind, "dim": m.dim, "Ts": m.Ts} if m.kind == "double_integrator" else
            {"kind": m.kind, "dim": m.dim, "Ts": m.Ts, "A": m.A.tolist(), "B": m.B.tolist()})


def _weight_data(M):
    return np.diag(M).tolist() if np.count_nonzero(M - np.diag(np.diag(M))) == 0 else M.tolist()


# ---------------------------------------------------------------- loading
class _Ctx:
    def __init__(self, file: str):
        self.file = file

    def fail(self, node, key, path: str, msg: str):
        line = None
        try:
            if key is not None and hasattr(node, "lc"):
                line = node.lc.key(key)[0] + 1 if isinstance(key, str) else node.lc.item(key)[0] + 1
            elif hasattr(node, "lc"):
                line = node.lc.line + 1
        except (KeyError, IndexError, TypeError, AttributeError):
            line = None
        raise ScenarioError(msg, file=self.file, line=line, key=path)


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))


def load_scenario(path) -> Scenario:
    """Read and validate a scenario file.

    Parameters
    ----------
    path : str or Path
        A YAML file (CONTRACT.md, "Scenario YAML").

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        Unreadable file, invalid YAML, unknown/duplicate/missing keys, wrong shapes or values;
        the message is one line ``FILE:LINE: KEY: problem``.

    Examples
    --------
    >>> sc = load_scenario("data/paper_fig3.yaml")        # doctest: +SKIP
    >>> sc.model.n, sc.model.m, [c.name for c in sc.corridors]   # doctest: +SKIP
    (4, 2, ['C1', 'C2'])
    """
    from ruamel.yaml import YAML
    from ruamel.yaml.error import YAMLError
    path = str(path)
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"cannot read file ({exc.__class__.__name__}: {exc})", file=path) from None
    yaml = YAML(typ="rt")
    yaml.allow_duplicate_keys = False
    try:
        doc = yaml.load(text)
    except YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        line = mark.line + 1 if mark is not None else None
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        if "duplicate key" in str(exc):
            problem = "duplicate key " + str(exc).split("found duplicate key")[-1].split("with value")[0].strip()
        raise ScenarioError(f"invalid YAML: {' '.join(str(problem).split())}", file=path, line=line) from None
    return validate(doc, file=path)


def validate(doc: Any, file: str = "<scenario>") -> Scenario:
    """Validate a parsed document (a mapping, as from YAML).

    Parameters
    ----------
    doc : mapping
        The parsed YAML (ruamel round-trip nodes give line numbers in messages).
    file : str
        Named in error messages and kept as ``Scenario.source``.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        On the first problem found.
    """
    ctx = _Ctx(file)
    if not isinstance(doc, dict):
        ctx.fail(doc, None, "(top level)", "the scenario must be a mapping of keys")
    _keys(ctx, doc, "", TOP_KEYS, REQUIRED_TOP)
    model = _model(ctx, doc["model"])
    cons = _constraints(ctx, doc["constraints"], model)
    dist = _disturbance(ctx, doc["disturbance"], model)
    term = _terminal(ctx, doc["terminal"], model)
    corridors = _corridors(ctx, doc, model, cons)
    obs = doc.get("obstacles")
    if obs is not None and not isinstance(obs, list):
        ctx.fail(doc, "obstacles", "obstacles", "must be a list of polygons" if model.dim == 2 else
                 "must be a list of point lists (convex polyhedra)")
    obstacles = tuple(_region(ctx, obs, i, f"obstacles[{i}]", model.dim) for i in range(len(obs or [])))
    grid = _grid(ctx, _section(ctx, doc, "grid"), model)
    types = _types(ctx, doc, model, cons, dist, grid)
    team = _team(ctx, doc["team"], model, cons, types) if doc.get("team") is not None else None
    coord = _section(ctx, doc, "coordination")
    _keys(ctx, coord, "coordination", {"alpha_min", "alpha_max", "comm_radius"}, set())
    amin = _pos(ctx, coord, "alpha_min", "coordination.alpha_min", default=0.5)
    amax = _pos(ctx, coord, "alpha_max", "coordination.alpha_max", default=30.0)
    if amax <= amin:
        ctx.fail(coord, "alpha_max", "coordination.alpha_max", f"must exceed alpha_min={amin}, got {amax}")
    perc = _section(ctx, doc, "perception")
    _keys(ctx, perc, "perception", {"radius"}, set())
    R = _pos(ctx, perc, "radius", "perception.radius", default=6.5)
    comm_node = _section(ctx, doc, "communication")
    _keys(ctx, comm_node, "communication", {"radius", "max_delay", "reference_step", "relay_radius", "relay_age",
                                                  "relay_max"},
          set())
    if "radius" in comm_node and "comm_radius" in coord:
        ctx.fail(coord, "comm_radius", "coordination.comm_radius",
                 "give the communication radius once (communication.radius is also set)")
    if "radius" in comm_node:
        comm = _pos(ctx, comm_node, "radius", "communication.radius")
    else:
        comm = _pos(ctx, coord, "comm_radius", "coordination.comm_radius", default=2.0 * R)
    max_delay = _int(ctx, comm_node, "max_delay", "communication.max_delay", default=0, minimum=0)
    ref_step = (_pos(ctx, comm_node, "reference_step", "communication.reference_step")
                if "reference_step" in comm_node else None)
    relay_r = (_pos(ctx, comm_node, "relay_radius", "communication.relay_radius")
               if "relay_radius" in comm_node else None)
    relay_age = _int(ctx, comm_node, "relay_age", "communication.relay_age", default=20, minimum=1)
    relay_max = _int(ctx, comm_node, "relay_max", "communication.relay_max", default=RELAY_MAX_DEFAULT,
                     minimum=1)
    if relay_max > RELAY_MAX_LIMIT:
        ctx.fail(comm_node, "relay_max", "communication.relay_max",
                 f"must be at most {RELAY_MAX_LIMIT} (entries per message), got {relay_max}")
    if team is not None:
        _check_start(ctx, doc["team"], team, obstacles, amin)
    sim = _section(ctx, doc, "simulation")
    _keys(ctx, sim, "simulation", {"steps", "seed"}, set())
    steps = _int(ctx, sim, "steps", "simulation.steps", default=800, minimum=1)
    seed = _int(ctx, sim, "seed", "simulation.seed", default=0, minimum=0)
    name = doc.get("name", Path(file).stem)
    if not isinstance(name, str) or not name:
        ctx.fail(doc, "name", "name", "must be a non-empty string")
    return Scenario(name, model, cons, dist, term, corridors, obstacles, team, grid, amin, amax, comm, R, steps,
                    seed, max_delay, ref_step, relay_r, relay_age, types, relay_max=relay_max, source=file)


# ---------------------------------------------------------------- helpers
def _section(ctx, doc, key):
    """An optional mapping section (absent or null: empty)."""
    node = doc.get(key)
    if node is None:
        return {}
    if not isinstance(node, dict):
        ctx.fail(doc, key, key, f"must be a mapping, got {_short(node)}")
    return node


def _keys(ctx, node, path, allowed, required):
    if not isinstance(node, dict):
        ctx.fail(node, None, path or "(top level)", "must be a mapping")
    for k in node:
        if k not in allowed:
            ctx.fail(node, k, f"{path}.{k}" if path else str(k),
                     f"unknown key (allowed: {', '.join(sorted(allowed))})")
    for k in sorted(required):
        if k not in node:
            ctx.fail(node, None, f"{path}.{k}" if path else k, "missing required key")


def _num(ctx, node, key, path, default=None):
    if key not in node:
        if default is None:
            ctx.fail(node, None, path, "missing required key")
        return float(default)
    v = node[key]
    if not _is_num(v):
        ctx.fail(node, key, path, f"must be a finite number, got {v!r}")
    return float(v)


def _pos(ctx, node, key, path, default=None):
    v = _num(ctx, node, key, path, default)
    if not v > 0:
        ctx.fail(node, key, path, f"must be > 0, got {v}")
    return v


def _int(ctx, node, key, path, default=None, minimum=0):
    if key not in node:
        return int(default)
    v = node[key]
    if not isinstance(v, int) or isinstance(v, bool) or v < minimum:
        ctx.fail(node, key, path, f"must be an integer >= {minimum}, got {v!r}")
    return int(v)


def _bad_entry(v, where=""):
    """(index, value, reason) of the first entry of a nested list that is not a finite number."""
    if isinstance(v, (list, tuple)):
        if not v:
            return where or "(value)", "[]", "is an empty list"
        for i, x in enumerate(v):
            bad = _bad_entry(x, f"{where}[{i}]")
            if bad:
                return bad
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return where or "(value)", _short(v), "is not a number"
    if not math.isfinite(float(v)):
        return where or "(value)", repr(float(v)), "is not finite"
    return None


def _array(ctx, node, key, path, shape, positive=False):
    """Numeric array of the given shape (None = any size on that axis)."""
    v = node[key]
    bad = _bad_entry(v)
    if bad is not None:
        where, val, why = bad
        if where == "(value)":
            ctx.fail(node, key, path, f"must be finite numbers of shape {_fmt(shape)}, got {val}")
        ctx.fail(node, key, path, f"entry {where} = {val} {why} (expected finite numbers of shape {_fmt(shape)})")
    try:
        arr = np.array(v, dtype=float)
    except ValueError:                     # ragged nesting
        ctx.fail(node, key, path, f"must have shape {_fmt(shape)}, got rows of different lengths: {_short(v)}")
    if arr.ndim != len(shape) or any(s is not None and s != t for s, t in zip(shape, arr.shape)):
        ctx.fail(node, key, path, f"must have shape {_fmt(shape)}, got {list(arr.shape)}")
    if positive and not np.all(arr > 0):
        ctx.fail(node, key, path, f"entries must be > 0, got {arr.tolist()}")
    return arr


def _fmt(shape):
    return "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"


def _short(v):
    s = repr(v if not hasattr(v, "items") else dict(v))
    return s if len(s) < 60 else s[:57] + "..."


# ---------------------------------------------------------------- sections
def _model(ctx, node, pre=""):
    _keys(ctx, node, f"{pre}model", {"kind", "dim", "Ts", "A", "B"}, {"Ts"})
    Ts = _pos(ctx, node, "Ts", f"{pre}model.Ts")
    kind = node.get("kind", "double_integrator" if "A" not in node else "linear")
    if kind not in ("double_integrator", "linear"):
        ctx.fail(node, "kind", f"{pre}model.kind", f"must be double_integrator or linear, got {kind!r}")
    dim = _int(ctx, node, "dim", f"{pre}model.dim", default=2, minimum=1)
    if kind == "double_integrator":
        if "A" in node or "B" in node:
            ctx.fail(node, "A" if "A" in node else "B", f"{pre}model",
                     "A and B are computed for kind double_integrator")
        I = np.eye(dim)
        A = np.block([[I, Ts * I], [np.zeros((dim, dim)), I]])
        B = np.vstack([Ts ** 2 / 2 * I, Ts * I])
    else:
        for k in ("A", "B"):
            if k not in node:
                ctx.fail(node, None, f"{pre}model.{k}", "missing required key for kind linear")
        A = _array(ctx, node, "A", f"{pre}model.A", (2 * dim, 2 * dim))
        B = _array(ctx, node, "B", f"{pre}model.B", (2 * dim, None))
    return Model(kind, dim, Ts, A, B)


def _constraints(ctx, node, model):
    _keys(ctx, node, "constraints", {"input_box", "velocity_box", "arena"}, {"input_box", "velocity_box", "arena"})
    ub = _array(ctx, node, "input_box", "constraints.input_box", (model.m,), positive=True)
    vb = _array(ctx, node, "velocity_box", "constraints.velocity_box", (model.dim,), positive=True)
    ar = node["arena"]
    _keys(ctx, ar, "constraints.arena", {"lower", "upper"}, {"lower", "upper"})
    lo = _array(ctx, ar, "lower", "constraints.arena.lower", (model.dim,))
    hi = _array(ctx, ar, "upper", "constraints.arena.upper", (model.dim,))
    if not np.all(hi > lo):
        ctx.fail(ar, "upper", "constraints.arena.upper", f"must exceed lower {lo.tolist()}, got {hi.tolist()}")
    return Constraints(ub, vb, lo, hi)


def _disturbance(ctx, node, model, pre="", default=None):
    """``default`` (a type's disturbance): (raw top-level Bd, top-level Disturbance) for missing keys."""
    _keys(ctx, node, f"{pre}disturbance", {"Bd", "box"}, {"box"} if default is None else set())
    bd = node.get("Bd", "input" if default is None else default[0])
    if isinstance(bd, str) and bd == "input":
        Bd = model.B
    elif isinstance(bd, str):
        ctx.fail(node, "Bd", f"{pre}disturbance.Bd", f"must be 'input' or a matrix, got {bd!r}")
    elif "Bd" not in node:
        Bd = default[1].Bd
    else:
        Bd = _array(ctx, node, "Bd", f"{pre}disturbance.Bd", (model.n, None))
    if "box" in node:
        box = _array(ctx, node, "box", f"{pre}disturbance.box", (Bd.shape[1],))
    else:
        box = default[1].box
        if box.shape != (Bd.shape[1],):
            ctx.fail(node, "Bd", f"{pre}disturbance.Bd", f"has {Bd.shape[1]} columns, the top-level box "
                                                          f"{len(box)} entries: give disturbance.box")
    if np.any(box < 0):
        ctx.fail(node, "box", f"{pre}disturbance.box", f"entries must be >= 0, got {box.tolist()}")
    return Disturbance(Bd, box)


def _weight(ctx, node, key, size, section):
    """A weight: a positive diagonal (list of ``size``) or a symmetric positive definite matrix."""
    v = node[key]
    flat = isinstance(v, list) and not any(isinstance(x, list) for x in v)
    arr = _array(ctx, node, key, f"{section}.{key}", (size,) if flat else (size, size))
    M = np.diag(arr) if arr.ndim == 1 else arr
    if not np.allclose(M, M.T) or np.min(np.linalg.eigvalsh(0.5 * (M + M.T))) <= 0:
        ctx.fail(node, key, f"{section}.{key}", "must be symmetric positive definite (or positive diagonal)")
    return M


def _terminal(ctx, node, model):
    _keys(ctx, node, "terminal", {"kind", "Q", "R", "epsilon"}, set())
    kind = node.get("kind", "max_rpi")
    if kind not in ("max_rpi", "min_rpi"):
        ctx.fail(node, "kind", "terminal.kind", f"must be max_rpi or min_rpi, got {kind!r}")
    Q = _weight(ctx, node, "Q", model.n, "terminal") if "Q" in node else np.eye(model.n)
    R = _weight(ctx, node, "R", model.m, "terminal") if "R" in node else 10 * np.eye(model.m)
    eps = _pos(ctx, node, "epsilon", "terminal.epsilon", default=0.05)
    return Terminal(kind, Q, R, eps)


def _check_start(ctx, node, team, obstacles, amin):
    """An infeasible start: a UAV inside an obstacle, or two UAVs closer than alpha_min.

    Vectorised (a KD-tree for the pairs): a team of thousands is checked in well under a second.
    """
    from scipy.spatial import cKDTree
    st = node["start"]
    ids = sorted(team.start)
    d = len(team.goal) // 2
    P = np.array([team.start[u][:d] for u in ids])
    for k, ob in enumerate(obstacles):
        if d == 2:
            e = np.roll(ob, -1, axis=0) - ob                     # counter-clockwise edges
            cross = (e[None, :, 0] * (P[:, None, 1] - ob[None, :, 1])
                     - e[None, :, 1] * (P[:, None, 0] - ob[None, :, 0]))
            inside = np.flatnonzero(np.all(cross > 0, axis=1))
        else:                                                    # strictly inside the hull
            from scipy.spatial import ConvexHull
            E = ConvexHull(ob).equations
            inside = np.flatnonzero(np.all(P @ E[:, :d].T + E[:, d] < 0, axis=1))
        if inside.size:
            u = ids[inside[0]]
            ctx.fail(st, u, f"team.start.{u}", f"position {P[inside[0]].tolist()} is inside obstacles[{k}]")
    pairs = cKDTree(P).query_pairs(amin, output_type="ndarray") if len(P) > 1 else np.zeros((0, 2), int)
    if len(pairs):
        dist = np.linalg.norm(P[pairs[:, 0]] - P[pairs[:, 1]], axis=1)
        close = pairs[dist < amin]
        if len(close):
            i, j = min((min(a, b), max(a, b)) for a, b in close)
            a, b = ids[i], ids[j]
            dd = float(np.linalg.norm(P[i] - P[j]))
            ctx.fail(st, b, f"team.start.{b}", f"is {dd:.3g} m from UAV {a}, closer than alpha_min={amin}")


def _grid(ctx, node, model):
    _keys(ctx, node, "grid", {"Q", "R", "position_box"}, set())
    Q = _weight(ctx, node, "Q", model.n, "grid") if "Q" in node else np.eye(model.n)
    R = _weight(ctx, node, "R", model.m, "grid") if "R" in node else np.eye(model.m)
    pb = (_array(ctx, node, "position_box", "grid.position_box", (model.dim,), positive=True)
          if "position_box" in node else np.full(model.dim, 0.6))
    return Grid(Q, R, pb)


def _region(ctx, parent, idx, path, dim):
    """A convex set of the position space: a polygon (dim 2) or a polyhedron (dim 3)."""
    if dim == 3:
        return _polyhedron(ctx, parent, idx, path)
    return _polygon(ctx, parent, idx, path, dim)


def _polyhedron(ctx, parent, idx, path):
    """A convex polyhedron, the convex hull of >= 4 points of R^3 that span a volume; shape (k, 3).

    The points are kept as given (the set is their hull; interior points are allowed)."""
    V = _array(ctx, parent, idx, path, (None, 3))
    if len(V) < 4:
        ctx.fail(parent, idx, path, f"a 3-D region needs at least 4 points (their convex hull), got {len(V)}")
    scale = max(1.0, float(np.abs(V).max()))
    sv = np.linalg.svd(V - V.mean(axis=0), compute_uv=False)
    flat = sv[2] <= 1e-9 * scale
    if not flat:
        from scipy.spatial import ConvexHull, QhullError
        try:
            flat = ConvexHull(V).volume <= 1e-12 * scale ** 3
        except QhullError:
            flat = True
    if flat:
        ctx.fail(parent, idx, path, "the points span no volume (all on one plane or line): the convex hull of a "
                                    "3-D region must be a solid")
    return V


def _polygon(ctx, parent, idx, path, dim):
    """A convex polygon (vertex list) in the plane, returned counter-clockwise, shape (k, 2)."""
    if dim != 2:
        ctx.fail(parent, idx, path, f"polygons need a 2-D position space, model.dim is {dim}")
    V = _array(ctx, parent, idx, path, (None, 2))
    if len(V) < 3:
        ctx.fail(parent, idx, path, f"a polygon needs at least 3 vertices, got {len(V)}")
    d = np.roll(V, -1, axis=0) - V
    scale1 = max(1.0, float(np.abs(V).max()))
    short = np.flatnonzero(np.linalg.norm(d, axis=1) <= 1e-12 * scale1)
    if len(short):
        k = int(short[0])
        ctx.fail(parent, idx, path, f"vertices {k} and {(k + 1) % len(V)} coincide (a repeated vertex: an edge of "
                                    f"length zero)")
    cross = d[:, 0] * np.roll(d, -1, axis=0)[:, 1] - d[:, 1] * np.roll(d, -1, axis=0)[:, 0]
    area = 0.5 * float(np.sum(V[:, 0] * np.roll(V[:, 1], -1) - np.roll(V[:, 0], -1) * V[:, 1]))
    scale = max(1.0, float(np.abs(V).max())) ** 2
    if abs(area) <= 1e-12 * scale:
        ctx.fail(parent, idx, path, "polygon is empty (zero area)")
    from scipy.spatial import ConvexHull
    hull_area = ConvexHull(V).volume
    if not (np.all(cross * np.sign(area) >= -1e-12 * scale) and abs(abs(area) - hull_area) <= 1e-9 * scale):
        ctx.fail(parent, idx, path, "polygon is not convex (or its vertices are not in order)")
    return V if area > 0 else V[::-1].copy()


def _corridors(ctx, doc, model, cons):
    node = doc["corridors"]
    if not isinstance(node, list) or not node:
        ctx.fail(doc, "corridors", "corridors", "must be a non-empty list")
    out, names = [], set()
    for i, c in enumerate(node):
        p = f"corridors[{i}]"
        _keys(ctx, c, p, {"name", "entrance", "exit", "R_in", "R_fin", "region", "max_sets", "max_facets",
                          "synthesis"},
              {"entrance", "exit", "region"})
        name = c.get("name", f"C{i + 1}")
        if not isinstance(name, str) or not name.isidentifier() or name in names:
            ctx.fail(c, "name", f"{p}.name", f"must be a unique identifier, got {name!r}")
        names.add(name)
        xin = _array(ctx, c, "entrance", f"{p}.entrance", (model.n,))
        xfin = _array(ctx, c, "exit", f"{p}.exit", (model.n,))
        region = _region(ctx, c, "region", f"{p}.region", model.dim)
        Rin = _pos(ctx, c, "R_in", f"{p}.R_in", default=1.0)
        Rfin = _pos(ctx, c, "R_fin", f"{p}.R_fin", default=1.0)
        max_sets = _int(ctx, c, "max_sets", f"{p}.max_sets", default=60, minimum=1)
        max_facets = (_int(ctx, c, "max_facets", f"{p}.max_facets", minimum=2 * model.n)
                      if "max_facets" in c else None)
        synthesis = c.get("synthesis", "auto")
        if synthesis not in SYNTHESIS:
            ctx.fail(c, "synthesis", f"{p}.synthesis", f"must be one of {', '.join(SYNTHESIS)}, got {synthesis!r}")
        from scipy.spatial import Delaunay
        tri = Delaunay(region)
        d = model.dim
        for key, x in (("entrance", xin), ("exit", xfin)):
            if tri.find_simplex(x[:d]) < 0:
                ctx.fail(c, key, f"{p}.{key}", f"position {x[:d].tolist()} is outside the corridor region")
            if np.any(x[:d] < cons.arena_lower) or np.any(x[:d] > cons.arena_upper):
                ctx.fail(c, key, f"{p}.{key}", f"position {x[:d].tolist()} is outside the arena")
            if np.any(np.abs(x[d:]) > cons.velocity_box):
                ctx.fail(c, key, f"{p}.{key}", f"velocity {x[d:].tolist()} exceeds velocity_box")
        if np.linalg.norm(xin[:d] - xfin[:d]) <= 1e-9 * max(1.0, float(np.abs(xfin[:d]).max())):
            ctx.fail(c, "entrance", f"{p}.entrance", "position must differ from the exit's (the two define the "
                     "corridor's axis)")
        if np.linalg.norm(model.A @ xfin - xfin) > 1e-9 * max(1.0, np.abs(xfin).max()):
            ctx.fail(c, "exit", f"{p}.exit", "must be an equilibrium with zero input (A x = x: zero velocity)")
        out.append(Corridor(name, xin, xfin, Rin, Rfin, region, max_sets, max_facets, synthesis))
    return tuple(out)


def _types(ctx, doc, model, cons, dist, grid):
    """``types: {NAME: {model, constraints: {input_box, velocity_box}, disturbance: {Bd, box}}}``,
    each key defaulting to the top level's (CONTRACT.md), and (extension) ``grid: {Q, R,
    position_box}``, each key defaulting to the top level's; a tuple of :class:`UavType`."""
    node = doc.get("types")
    if node is None:
        return ()
    if not isinstance(node, dict) or not node:
        ctx.fail(doc, "types", "types", f"must be a non-empty mapping of type names, got {_short(node)}")
    raw_bd = doc["disturbance"].get("Bd", "input") if isinstance(doc["disturbance"], dict) else "input"
    out = []
    for name, t in node.items():
        p = f"types.{name}"
        if not isinstance(name, str) or not name.isidentifier():
            ctx.fail(node, name, p, f"a type name must be an identifier, got {name!r}")
        if t is None:
            t = {}
        _keys(ctx, t, p, {"model", "constraints", "disturbance", "grid"}, set())
        if "model" in t:
            tm = _model(ctx, t["model"], f"{p}.")
            for attr, what in (("dim", "model.dim"), ("Ts", "model.Ts"), ("m", "the input dimension")):
                if getattr(tm, attr) != getattr(model, attr):
                    ctx.fail(t, "model", f"{p}.model", f"must have the top level's {what} "
                                                       f"({getattr(model, attr)}), got {getattr(tm, attr)}")
        else:
            tm = model
        cn = _section(ctx, t, "constraints")
        _keys(ctx, cn, f"{p}.constraints", {"input_box", "velocity_box"}, set())
        ub = (_array(ctx, cn, "input_box", f"{p}.constraints.input_box", (tm.m,), positive=True)
              if "input_box" in cn else cons.input_box)
        vb = (_array(ctx, cn, "velocity_box", f"{p}.constraints.velocity_box", (tm.dim,), positive=True)
              if "velocity_box" in cn else cons.velocity_box)
        td = _disturbance(ctx, _section(ctx, t, "disturbance"), tm, f"{p}.", (raw_bd, dist))
        if td.Bd.shape[1] != dist.Bd.shape[1]:
            ctx.fail(t, "disturbance", f"{p}.disturbance.Bd", f"must have the top level's number of disturbance "
                                                              f"inputs ({dist.Bd.shape[1]}), got {td.Bd.shape[1]}")
        gn = _section(ctx, t, "grid")
        _keys(ctx, gn, f"{p}.grid", {"Q", "R", "position_box"}, set())
        tg = Grid(_weight(ctx, gn, "Q", tm.n, f"{p}.grid") if "Q" in gn else grid.Q,
                  _weight(ctx, gn, "R", tm.m, f"{p}.grid") if "R" in gn else grid.R,
                  _array(ctx, gn, "position_box", f"{p}.grid.position_box", (tm.dim,), positive=True)
                  if "position_box" in gn else grid.position_box)
        out.append(UavType(name, tm, Constraints(ub, vb, cons.arena_lower, cons.arena_upper), td, tg))
    return tuple(out)


def _team(ctx, node, model, cons, types=()):
    _keys(ctx, node, "team", {"levels", "start", "goal", "spacing", "types"}, {"levels", "start", "goal"})
    lv = node["levels"]
    if not isinstance(lv, list) or not lv or not all(isinstance(l, list) and l for l in lv):
        ctx.fail(node, "levels", "team.levels", "must be a non-empty list of non-empty lists of UAV ids")
    ids = [u for l in lv for u in l]
    if not all(isinstance(u, int) and not isinstance(u, bool) for u in ids) or sorted(ids) != list(range(1, len(ids) + 1)):
        ctx.fail(node, "levels", "team.levels", f"must hold the ids 1..L once each, got {_short(ids)}")
    if len(lv[0]) != 1:
        ctx.fail(node, "levels", "team.levels", "the first level must hold exactly one leader")
    st = node["start"]
    if not isinstance(st, dict) or sorted(map(str, st)) != sorted(map(str, ids)):
        ctx.fail(node, "start", "team.start", f"must give a start for each UAV id 1..{len(ids)}")
    start = {}
    for u in sorted(st):
        p = _array(ctx, st, u, f"team.start.{u}", (None,))
        if p.size == model.dim:
            p = np.concatenate([p, np.zeros(model.dim)])
        if p.size != model.n:
            ctx.fail(st, u, f"team.start.{u}", f"must have {model.dim} (position) or {model.n} entries, got {p.size}")
        if np.any(p[:model.dim] < cons.arena_lower) or np.any(p[:model.dim] > cons.arena_upper):
            ctx.fail(st, u, f"team.start.{u}", f"position {p[:model.dim].tolist()} is outside the arena")
        start[int(u)] = p
    goal = _array(ctx, node, "goal", "team.goal", (model.n,))
    spacing = _pos(ctx, node, "spacing", "team.spacing", default=2.0)
    tt = {}
    if node.get("types") is not None:
        tn = node["types"]
        if not isinstance(tn, dict):
            ctx.fail(node, "types", "team.types", f"must be a mapping UAV id -> type name, got {_short(tn)}")
        names = {ty.name for ty in types}
        for u, name in tn.items():
            try:
                uid = int(u)
            except (TypeError, ValueError):
                uid = None
            if uid is None or isinstance(u, bool) or str(uid) != str(u).strip() or uid not in start:
                ctx.fail(tn, u, f"team.types.{u}", f"is not a UAV id of the team (1..{len(ids)})")
            if uid in tt:
                ctx.fail(tn, u, f"team.types.{u}", "UAV id given twice")
            if not isinstance(name, str) or name not in names:
                ctx.fail(tn, u, f"team.types.{u}", f"unknown type {name!r} (types: "
                                                   f"{', '.join(sorted(names)) or 'none defined'})")
            tt[uid] = name
    return Team(tuple(tuple(l) for l in lv), start, goal, spacing, tt)
