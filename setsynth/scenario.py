"""Scenario files: YAML in, frozen validated objects out (CONTRACT.md, "Scenario YAML").

Every error is a :class:`~setsynth.errors.ScenarioError` whose message is one
line: ``FILE:LINE: KEY: what is wrong``. Unknown and duplicate keys are errors.
"""
from __future__ import annotations

import hashlib
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ScenarioError

TOP_KEYS = {"name", "model", "constraints", "disturbance", "terminal", "corridors", "obstacles", "team",
            "coordination", "perception", "simulation", "grid"}
REQUIRED_TOP = {"model", "constraints", "disturbance", "terminal", "corridors"}


# ---------------------------------------------------------------- frozen objects
@dataclass(frozen=True)
class Model:
    kind: str
    dim: int                 # position dimension; the state is [position, velocity]
    Ts: float
    A: np.ndarray
    B: np.ndarray

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]


@dataclass(frozen=True)
class Constraints:
    input_box: np.ndarray
    velocity_box: np.ndarray
    arena_lower: np.ndarray
    arena_upper: np.ndarray


@dataclass(frozen=True)
class Disturbance:
    Bd: np.ndarray
    box: np.ndarray


@dataclass(frozen=True)
class Terminal:
    kind: str
    Q: np.ndarray
    R: np.ndarray
    epsilon: float


@dataclass(frozen=True)
class Grid:
    """The grid command governor's terminal pair: gain K (LQR of Q, R) and Ξ_0 (max RPI of A+BK
    inside |p| <= position_box, the velocity box and K z ∈ U)."""
    Q: np.ndarray
    R: np.ndarray
    position_box: np.ndarray


@dataclass(frozen=True)
class Corridor:
    name: str
    entrance: np.ndarray
    exit: np.ndarray
    R_in: float
    R_fin: float
    region: np.ndarray        # polygon vertices, counter-clockwise, shape (k, dim)
    max_sets: int
    max_facets: int = 512     # facet budget of every T_j (docs/method.md §1, bounded recursion)


@dataclass(frozen=True)
class Team:
    levels: tuple
    start: dict
    goal: np.ndarray
    spacing: float


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. ``data`` is the canonical plain-data form (what is hashed and stored)."""

    name: str
    model: Model
    constraints: Constraints
    disturbance: Disturbance
    terminal: Terminal
    corridors: tuple
    obstacles: tuple
    team: Team | None
    grid: Grid
    alpha_min: float
    alpha_max: float
    comm_radius: float
    perception_radius: float
    steps: int
    seed: int
    source: str = ""
    data: dict = field(default_factory=dict, compare=False, repr=False)

    def canonical_yaml(self) -> str:
        from ruamel.yaml import YAML
        y = YAML(typ="safe", pure=True)
        y.default_flow_style = None
        buf = io.StringIO()
        y.dump(self.data, buf)
        return buf.getvalue()

    def sha256(self) -> str:
        """Hash of the validated content (not of the file's formatting)."""
        text = json.dumps(self.data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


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

    Raises
    ------
    ScenarioError
        Unreadable file, invalid YAML, unknown/duplicate/missing keys, wrong shapes or values.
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
    """Validate a parsed document (a mapping, as from YAML)."""
    ctx = _Ctx(file)
    if not isinstance(doc, dict):
        ctx.fail(doc, None, "(top level)", "the scenario must be a mapping of keys")
    _keys(ctx, doc, "", TOP_KEYS, REQUIRED_TOP)
    model = _model(ctx, doc["model"])
    dim = model.dim
    cons = _constraints(ctx, doc["constraints"], model)
    dist = _disturbance(ctx, doc["disturbance"], model)
    term = _terminal(ctx, doc["terminal"], model)
    corridors = _corridors(ctx, doc, model, cons)
    obstacles = tuple(_polygon(ctx, doc.get("obstacles") or [], i, f"obstacles[{i}]", dim, doc.get("obstacles"))
                      for i in range(len(doc.get("obstacles") or [])))
    if "obstacles" in doc and not isinstance(doc["obstacles"], list):
        ctx.fail(doc, "obstacles", "obstacles", "must be a list of polygons")
    team = _team(ctx, doc["team"], model, cons) if doc.get("team") is not None else None
    grid = _grid(ctx, doc.get("grid") or {}, model)
    coord = doc.get("coordination") or {}
    _keys(ctx, coord, "coordination", {"alpha_min", "alpha_max", "comm_radius"}, set())
    amin = _pos(ctx, coord, "alpha_min", "coordination.alpha_min", default=0.5)
    amax = _pos(ctx, coord, "alpha_max", "coordination.alpha_max", default=30.0)
    if amax <= amin:
        ctx.fail(coord, "alpha_max", "coordination.alpha_max", f"must exceed alpha_min={amin}, got {amax}")
    perc = doc.get("perception") or {}
    _keys(ctx, perc, "perception", {"radius"}, set())
    R = _pos(ctx, perc, "radius", "perception.radius", default=6.5)
    comm = _pos(ctx, coord, "comm_radius", "coordination.comm_radius", default=2.0 * R)
    if team is not None:
        _check_start(ctx, doc["team"], team, obstacles, amin)
    sim = doc.get("simulation") or {}
    _keys(ctx, sim, "simulation", {"steps", "seed"}, set())
    steps = _int(ctx, sim, "steps", "simulation.steps", default=800, minimum=1)
    seed = _int(ctx, sim, "seed", "simulation.seed", default=0, minimum=0)
    name = doc.get("name", Path(file).stem)
    if not isinstance(name, str) or not name:
        ctx.fail(doc, "name", "name", "must be a non-empty string")
    data = {
        "name": name,
        "model": ({"kind": model.kind, "dim": dim, "Ts": model.Ts} if model.kind == "double_integrator" else
                  {"kind": model.kind, "dim": dim, "Ts": model.Ts, "A": model.A.tolist(), "B": model.B.tolist()}),
        "constraints": {"input_box": cons.input_box.tolist(), "velocity_box": cons.velocity_box.tolist(),
                        "arena": {"lower": cons.arena_lower.tolist(), "upper": cons.arena_upper.tolist()}},
        "disturbance": {"Bd": dist.Bd.tolist(), "box": dist.box.tolist()},
        "terminal": {"kind": term.kind, "Q": np.diag(term.Q).tolist() if _isdiag(term.Q) else term.Q.tolist(),
                     "R": np.diag(term.R).tolist() if _isdiag(term.R) else term.R.tolist(), "epsilon": term.epsilon},
        "corridors": [{"name": c.name, "entrance": c.entrance.tolist(), "exit": c.exit.tolist(), "R_in": c.R_in,
                       "R_fin": c.R_fin, "region": c.region.tolist(), "max_sets": c.max_sets,
                       "max_facets": c.max_facets} for c in corridors],
        "obstacles": [o.tolist() for o in obstacles],
        "coordination": {"alpha_min": amin, "alpha_max": amax, "comm_radius": comm},
        "perception": {"radius": R},
        "simulation": {"steps": steps, "seed": seed},
    }
    if team is not None:
        data["team"] = {"levels": [list(lv) for lv in team.levels],
                        "start": {int(k): v.tolist() for k, v in team.start.items()},
                        "goal": team.goal.tolist(), "spacing": team.spacing}
    data["grid"] = {"Q": np.diag(grid.Q).tolist() if _isdiag(grid.Q) else grid.Q.tolist(),
                    "R": np.diag(grid.R).tolist() if _isdiag(grid.R) else grid.R.tolist(),
                    "position_box": grid.position_box.tolist()}
    return Scenario(name, model, cons, dist, term, corridors, obstacles, team, grid, amin, amax, comm, R, steps,
                    seed, source=file, data=data)


def _isdiag(M):
    return np.count_nonzero(M - np.diag(np.diag(M))) == 0


# ---------------------------------------------------------------- helpers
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


def _array(ctx, node, key, path, shape, positive=False):
    """Numeric array of the given shape (None = any size on that axis)."""
    v = node[key] if isinstance(node, dict) else node[key]
    try:
        arr = np.array(v, dtype=float) if _all_num(v) else None
    except (TypeError, ValueError):
        arr = None
    if arr is None:
        ctx.fail(node, key, path, f"must be numbers of shape {_fmt(shape)}, got {_short(v)}")
    if arr.ndim != len(shape) or any(s is not None and s != t for s, t in zip(shape, arr.shape)):
        ctx.fail(node, key, path, f"must have shape {_fmt(shape)}, got {list(arr.shape)}")
    if positive and not np.all(arr > 0):
        ctx.fail(node, key, path, f"entries must be > 0, got {arr.tolist()}")
    return arr


def _all_num(v):
    if isinstance(v, (list, tuple)):
        return len(v) > 0 and all(_all_num(x) for x in v)
    return _is_num(v)


def _fmt(shape):
    return "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"


def _short(v):
    s = repr(v if not hasattr(v, "items") else dict(v))
    return s if len(s) < 60 else s[:57] + "..."


# ---------------------------------------------------------------- sections
def _model(ctx, node):
    _keys(ctx, node, "model", {"kind", "dim", "Ts", "A", "B"}, {"Ts"})
    Ts = _pos(ctx, node, "Ts", "model.Ts")
    kind = node.get("kind", "double_integrator" if "A" not in node else "linear")
    if kind not in ("double_integrator", "linear"):
        ctx.fail(node, "kind", "model.kind", f"must be double_integrator or linear, got {kind!r}")
    dim = _int(ctx, node, "dim", "model.dim", default=2, minimum=1)
    if kind == "double_integrator":
        if "A" in node or "B" in node:
            ctx.fail(node, "A" if "A" in node else "B", "model", "A and B are computed for kind double_integrator")
        I = np.eye(dim)
        A = np.block([[I, Ts * I], [np.zeros((dim, dim)), I]])
        B = np.vstack([Ts ** 2 / 2 * I, Ts * I])
    else:
        for k in ("A", "B"):
            if k not in node:
                ctx.fail(node, None, f"model.{k}", "missing required key for kind linear")
        A = _array(ctx, node, "A", "model.A", (2 * dim, 2 * dim))
        B = _array(ctx, node, "B", "model.B", (2 * dim, None))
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


def _disturbance(ctx, node, model):
    _keys(ctx, node, "disturbance", {"Bd", "box"}, {"box"})
    bd = node.get("Bd", "input")
    if bd == "input":
        Bd = model.B.copy()
    elif isinstance(bd, str):
        ctx.fail(node, "Bd", "disturbance.Bd", f"must be 'input' or a matrix, got {bd!r}")
    else:
        Bd = _array(ctx, node, "Bd", "disturbance.Bd", (model.n, None))
    box = _array(ctx, node, "box", "disturbance.box", (Bd.shape[1],))
    if np.any(box < 0):
        ctx.fail(node, "box", "disturbance.box", f"entries must be >= 0, got {box.tolist()}")
    return Disturbance(Bd, box)


def _weight(ctx, node, key, size, section="terminal"):
    v = node[key]
    arr = _array(ctx, node, key, f"{section}.{key}", (size,) if _all_num(v) and np.ndim(v) == 1 else (size, size))
    M = np.diag(arr) if arr.ndim == 1 else arr
    if not np.allclose(M, M.T) or np.min(np.linalg.eigvalsh(0.5 * (M + M.T))) <= 0:
        ctx.fail(node, key, f"{section}.{key}", "must be symmetric positive definite (or positive diagonal)")
    return M


def _terminal(ctx, node, model):
    _keys(ctx, node, "terminal", {"kind", "Q", "R", "epsilon"}, set())
    kind = node.get("kind", "max_rpi")
    if kind not in ("max_rpi", "min_rpi"):
        ctx.fail(node, "kind", "terminal.kind", f"must be max_rpi or min_rpi, got {kind!r}")
    Q = _weight(ctx, node, "Q", model.n) if "Q" in node else np.eye(model.n)
    R = _weight(ctx, node, "R", model.m) if "R" in node else 10 * np.eye(model.m)
    eps = _pos(ctx, node, "epsilon", "terminal.epsilon", default=0.05)
    return Terminal(kind, Q, R, eps)


def _check_start(ctx, node, team, obstacles, amin):
    """An infeasible start: a UAV inside an obstacle, or two UAVs closer than alpha_min."""
    st = node["start"]
    ids = sorted(team.start)
    for u in ids:
        p = team.start[u][:2]
        for k, ob in enumerate(obstacles):
            e = np.roll(ob, -1, axis=0) - ob
            cross = e[:, 0] * (p[1] - ob[:, 1]) - e[:, 1] * (p[0] - ob[:, 0])
            if np.all(cross > 0):
                ctx.fail(st, u, f"team.start.{u}", f"position {p.tolist()} is inside obstacles[{k}]")
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            dist = float(np.linalg.norm(team.start[a][:2] - team.start[b][:2]))
            if dist < amin:
                ctx.fail(st, b, f"team.start.{b}", f"is {dist:.3g} m from UAV {a}, closer than alpha_min={amin}")


def _grid(ctx, node, model):
    _keys(ctx, node, "grid", {"Q", "R", "position_box"}, set())
    Q = _weight(ctx, node, "Q", model.n, "grid") if "Q" in node else np.eye(model.n)
    R = _weight(ctx, node, "R", model.m, "grid") if "R" in node else np.eye(model.m)
    pb = (_array(ctx, node, "position_box", "grid.position_box", (model.dim,), positive=True)
          if "position_box" in node else np.full(model.dim, 0.6))
    return Grid(Q, R, pb)


def _polygon(ctx, parent, idx, path, dim, holder=None):
    if dim != 2:
        ctx.fail(parent, idx, path, f"polygons need a 2-D position space, model.dim is {dim}")
    V = _array(ctx, parent, idx, path, (None, 2))
    if len(V) < 3:
        ctx.fail(parent, idx, path, f"a polygon needs at least 3 vertices, got {len(V)}")
    d = np.roll(V, -1, axis=0) - V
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
        _keys(ctx, c, p, {"name", "entrance", "exit", "R_in", "R_fin", "region", "max_sets", "max_facets"},
              {"entrance", "exit", "region"})
        name = c.get("name", f"C{i + 1}")
        if not isinstance(name, str) or not name.isidentifier() or name in names:
            ctx.fail(c, "name", f"{p}.name", f"must be a unique identifier, got {name!r}")
        names.add(name)
        xin = _array(ctx, c, "entrance", f"{p}.entrance", (model.n,))
        xfin = _array(ctx, c, "exit", f"{p}.exit", (model.n,))
        region = _polygon(ctx, c, "region", f"{p}.region", model.dim)
        Rin = _pos(ctx, c, "R_in", f"{p}.R_in", default=1.0)
        Rfin = _pos(ctx, c, "R_fin", f"{p}.R_fin", default=1.0)
        max_sets = _int(ctx, c, "max_sets", f"{p}.max_sets", default=60, minimum=1)
        max_facets = _int(ctx, c, "max_facets", f"{p}.max_facets", default=Corridor.max_facets,
                          minimum=2 * model.n + 2)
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
        if np.linalg.norm(model.A @ xfin - xfin) > 1e-9 * max(1.0, np.abs(xfin).max()):
            ctx.fail(c, "exit", f"{p}.exit", "must be an equilibrium with zero input (A x = x: zero velocity)")
        out.append(Corridor(name, xin, xfin, Rin, Rfin, region, max_sets, max_facets))
    return tuple(out)


def _team(ctx, node, model, cons):
    _keys(ctx, node, "team", {"levels", "start", "goal", "spacing"}, {"levels", "start", "goal"})
    lv = node["levels"]
    if not isinstance(lv, list) or not lv or not all(isinstance(l, list) and l for l in lv):
        ctx.fail(node, "levels", "team.levels", "must be a non-empty list of non-empty lists of UAV ids")
    ids = [u for l in lv for u in l]
    if not all(isinstance(u, int) and not isinstance(u, bool) for u in ids) or sorted(ids) != list(range(1, len(ids) + 1)):
        ctx.fail(node, "levels", "team.levels", f"must hold the ids 1..L once each, got {ids}")
    if len(lv[0]) != 1:
        ctx.fail(node, "levels", "team.levels", "the first level must hold exactly one leader")
    st = node["start"]
    if not isinstance(st, dict) or sorted(st) != sorted(ids):
        ctx.fail(node, "start", "team.start", f"must give a start for each UAV id {sorted(ids)}")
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
    return Team(tuple(tuple(l) for l in lv), start, goal, spacing)
