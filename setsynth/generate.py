"""Big-team scenarios, generated (``setsynth scenario grid``; issue 9).

:func:`grid_scenario` writes the YAML text of a mission for ``n_uav`` UAVs: a leader, then levels of
``level_width`` (the last one takes what is left), standing at rest on the grid slots of the
runtime's formation rule (:mod:`setsynth.formation`), heading north (+y: the leader's first heading,
its corridor straight ahead). Slot of a member of level s with lateral coordinate l (leader at ``start``)::

    start + spacing · (l, −(s − 1))

The model, constraints, disturbance and sensing radii are those of the reference scenario
(``data/paper_fig3.yaml``). One corridor like the reference C1 (2 m wide, 21.5 m of walls, the walls
span the whole arena so that the corridor is the only way north) lies on the route:

* ``corridor=True``: ``corridor_gap`` metres ahead of the leader; the goal lies past the exit, far
  enough for the whole grid to form behind the leader clear of the walls;
* ``corridor=False``: the scenario schema needs a corridor, so it is put ``far`` metres ahead
  (out of the perception radius for any short run: the team flies north in the open; the leader's
  target is the corridor's entrance). This is the benchmark's "far from any corridor".

Start check. The certified protocol (docs/method.md §7, (A3)) needs every pair of start hold sets
``r + PΞ_0`` at least α_min apart. Slots are ``spacing`` apart along an axis at least (topology.py),
and the reference's hold set is σ = 1.7 m wide at most, so ``spacing >= 2.5`` leaves 0.8 m; 2.5 m is
also what the runtime raises the reference's spacing to (runtime/team.py), so the team starts in
formation. A model of another size needs its own spacing (``spacing=``); ``simulate`` checks (A3).

This module imports only the standard library and numpy (and :mod:`setsynth.formation`).
"""
from __future__ import annotations

import numpy as np

from .formation import laterals
from .scenario import RELAY_MAX_DEFAULT, RELAY_MAX_LIMIT

#: the reference scenario's model and everything that is not geometry (data/paper_fig3.yaml)
_HEADER = """\
model: {{kind: double_integrator, dim: 2, Ts: 0.5}}
constraints:
  input_box: [0.5, 0.5]
  velocity_box: [2.0, 2.0]
  arena: {{lower: {lo}, upper: {hi}}}
disturbance: {{Bd: input, box: [0.05, 0.05]}}
terminal: {{kind: max_rpi, Q: [1, 1, 1, 1], R: [10, 10]}}
"""

#: corridor region width (m) and wall length (m), as the reference C1
CORRIDOR_WIDTH = 2.0
PERCEPTION_RADIUS = 6.5          # R (m): the scenario's default communication radius is 2 R
RELAY_BUDGET = 8                 # a spanning relay radius: relay_max = 8 ⌈√L / 8⌉ (docs §7.8 "Relay budget")
CORRIDOR_LENGTH = 21.5


def level_sizes(n_uav: int, level_width: int) -> list:
    """``[1, w, w, …, rest]``: a leader, then levels of ``level_width`` (the last takes what is left)."""
    n_uav, level_width = _check_int("n_uav", n_uav, 1), _check_int("level_width", level_width, 1)
    sizes, left = [1], n_uav - 1
    while left > 0:
        sizes.append(min(level_width, left))
        left -= sizes[-1]
    return sizes


def grid_starts(sizes, spacing: float, leader=(0.0, 0.0)) -> np.ndarray:
    """Start positions on the formation rule, heading +y.

    Parameters
    ----------
    sizes : list of int, shape (S,)
        Level sizes, ``sizes[0] == 1`` (the leader).
    spacing : float
        Slot offset scale (m).
    leader : (2,) float
        The leader's start.

    Returns
    -------
    ndarray, shape (L, 2)
        Row k is UAV k + 1; UAVs are numbered level by level, left to right.
    """
    out = []
    for s, q in enumerate(sizes, start=1):
        for lat in laterals(q, s):
            out.append((leader[0] + spacing * lat, leader[1] - spacing * (s - 1)))
    return np.array(out, float)


def grid_scenario(n_uav: int, level_width: int, corridor: bool = True, spacing: float | None = None, *,
                  name: str | None = None, corridor_gap: float = 12.0, far: float = 1000.0,
                  margin: float = 15.0, steps: int | None = None, seed: int = 0,
                  comm_radius: float | None = None, relay_radius: float | None = None,
                  relay_max: int | None = None) -> str:
    """YAML text of a big-team mission (valid for :func:`setsynth.scenario.load_scenario`).

    Parameters
    ----------
    n_uav : int
        Number of UAVs L >= 1.
    level_width : int
        Members per level after the leader (the last level may be smaller).
    corridor : bool
        True: a corridor ``corridor_gap`` m ahead of the leader on the route, the goal past it.
        False: the (mandatory) corridor ``far`` m ahead: the team flies in the open.
    spacing : float, optional
        Slot offset scale (m); default 2.5 (the certified spacing of the reference model).
    name : str, optional
        Scenario name (default ``grid-<L>x<W>``).
    corridor_gap, far, margin : float
        Leader-to-entrance distance (m) with and without a near corridor; free border of the arena.
    steps : int, optional
        ``simulation.steps`` (default: 200 + 60 L with a near corridor — about 37 steps per UAV go
        into the corridor — else 40).
    seed : int
        ``simulation.seed``.
    comm_radius, relay_radius : float, optional
        ``communication.radius`` and ``communication.relay_radius`` (m); default: the scenario's
        radius (2 R = 13 m) and a relay radius that spans the team at its start: the diagonal of
        the starts' bounding box, rounded up to a metre, when that exceeds the scenario default
        (twice the radius). A UAV farther than radius + relay radius from every other's neighbours
        is never refreshed, and its disk grows until it freezes them (docs/method.md §7.4, §7.8
        "relays"); the relayed entries per message are capped (``relay_max``), so the wide relay
        radius costs no more deliveries.
    relay_max : int, optional
        ``communication.relay_max``: relayed entries per message at most; default: the scenario
        default 16, raised to 8 ⌈√L / 8⌉ when the relay radius written spans the team (32 for
        1000 UAVs): a window over n eligible entries gives each of them out once per ⌈n / relay_max⌉
        steps, too rarely for a thousand (docs/method.md §7.8, "Relay budget").

    Returns
    -------
    str
        The scenario YAML.

    Raises
    ------
    ValueError
        ``n_uav`` or ``level_width`` not a positive integer, ``spacing`` or a distance not positive.

    Examples
    --------
    >>> text = grid_scenario(10, 3, corridor=False)
    >>> "levels: [[1], [2, 3, 4], [5, 6, 7], [8, 9, 10]]" in text
    True
    """
    sizes = level_sizes(n_uav, level_width)
    spacing = 2.5 if spacing is None else _check_pos("spacing", spacing)
    for key, v in (("corridor_gap", corridor_gap), ("far", far), ("margin", margin)):
        _check_pos(key, v)
    P = grid_starts(sizes, spacing)
    half = float(np.max(np.abs(P[:, 0]))) if len(P) else 0.0
    depth = float(-np.min(P[:, 1]))
    y_in = corridor_gap if corridor else far                  # the entrance (wall start)
    y_out = y_in + CORRIDOR_LENGTH                            # the exit (wall end)
    # the goal: past the exit by the grid's depth plus room for the departure and the exit keep-out
    goal_y = y_out + depth + 3.0 * spacing + 10.0
    X = max(half, 10.0) + margin                              # arena half width
    lo = [-X, -depth - margin]
    hi = [X, (goal_y if corridor else y_out + 1.5) + margin]
    w = CORRIDOR_WIDTH / 2.0
    ids = list(range(1, n_uav + 1))
    levels, k = [], 0
    for q in sizes:
        levels.append(ids[k:k + q])
        k += q
    if steps is None:
        steps = 200 + 60 * n_uav if corridor else 40
    steps = _check_int("steps", steps, 1)
    com = {}
    if comm_radius is not None:
        com["radius"] = _check_pos("comm_radius", comm_radius)
    if relay_radius is not None:
        com["relay_radius"] = _check_pos("relay_radius", relay_radius)
    else:                           # the team's span at the start, if wider than the default 2 · radius
        span = float(np.ceil(np.hypot(*(P.max(axis=0) - P.min(axis=0))))) if len(P) else 0.0
        if span > 2.0 * (com.get("radius", 2.0 * PERCEPTION_RADIUS)):
            com["relay_radius"] = span
    if relay_max is not None:
        com["relay_max"] = _check_int("relay_max", relay_max, 1)
        if com["relay_max"] > RELAY_MAX_LIMIT:
            raise ValueError(f"relay_max must be at most {RELAY_MAX_LIMIT} (entries per message), got {relay_max}")
    elif "relay_radius" in com and relay_radius is None:    # the spanning radius: a budget that grows with √L
        budget = RELAY_BUDGET * int(np.ceil(np.sqrt(n_uav) / RELAY_BUDGET))
        if budget > RELAY_MAX_DEFAULT:
            com["relay_max"] = budget
    f = _num
    opts = "".join(f" --{k.replace('_', '-')} {f(v)}" for k, v in (("comm_radius", comm_radius),
                                                                      ("relay_radius", relay_radius),
                                                                      ("relay_max", relay_max),
                                                                      ("steps", steps)) if v is not None)
    lines = [f"# Generated by `setsynth scenario grid --uavs {n_uav} --width {level_width} "
             f"--{'' if corridor else 'no-'}corridor --spacing {f(spacing)}{opts}` (setsynth/generate.py).",
             f"name: {name or f'grid-{n_uav}x{level_width}'}",
             _HEADER.format(lo=_vec(lo), hi=_vec(hi)).rstrip("\n"),
             "corridors:",
             "  - name: C1",
             f"    entrance: {_vec([0.0, y_in, 0.0, 0.0])}",
             f"    exit: {_vec([0.0, y_out, 0.0, 0.0])}",
             "    R_in: 1.0",
             "    R_fin: 1.0",
             f"    region: {_vec([[-w, y_in - 1.5], [w, y_in - 1.5], [w, y_out + 1.5], [-w, y_out + 1.5]])}",
             "    max_sets: 60",
             "obstacles:",
             f"  - {_vec([[-X, y_in], [-w, y_in], [-w, y_out], [-X, y_out]])}",
             f"  - {_vec([[w, y_in], [X, y_in], [X, y_out], [w, y_out]])}",
             "team:",
             f"  levels: {levels}".replace("'", ""),
             "  start:"]
    lines += [f"    {u}: {_vec(p)}" for u, p in zip(ids, P)]
    lines += [f"  goal: {_vec([0.0, goal_y if corridor else y_in, 0.0, 0.0])}",
              f"  spacing: {f(spacing)}",
              "coordination: {alpha_min: 0.5, alpha_max: 30.0}",
              f"perception: {{radius: {f(PERCEPTION_RADIUS)}}}"]
    if com:
        lines.append("communication: {" + ", ".join(f"{k}: {f(v)}" for k, v in com.items()) + "}")
    lines += [
              f"simulation: {{steps: {steps}, seed: {_check_int('seed', seed, 0)}}}"]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------ formatting and checks
def _num(v) -> str:
    v = float(round(float(v), 9)) + 0.0          # + 0.0: no "-0.0"
    return str(int(v)) if v == int(v) and abs(v) < 1e15 else repr(v)


def _vec(v) -> str:
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_vec(x) for x in v) + "]"
    return _num(v)


def _check_int(key, v, minimum):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < minimum:
        raise ValueError(f"{key} must be an integer >= {minimum}, got {v!r}")
    return int(v)


def _check_pos(key, v):
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not np.isfinite(v) \
            or v <= 0:
        raise ValueError(f"{key} must be a positive number, got {v!r}")
    return float(v)


def corridor_scenario(angle_deg: float, *, length: float = 21.5, width: float = 2.0, margin: float = 1.5,
                      dim: int = 2, elevation_deg: float = 0.0, height: float | None = None,
                      name: str | None = None) -> str:
    """The YAML text of a corridor-only file: C1 of the reference, turned by an angle.

    The corridor runs from the entrance to the exit (``length`` metres apart, the exit at the
    origin), at ``angle_deg`` from the +x axis in the horizontal plane (and ``elevation_deg`` above
    it in 3-D); its region is the ``width``-wide box around that segment (``height`` tall in 3-D,
    default ``width``), ``margin`` metres longer at both ends. Model and constraints are the
    reference's (per axis in 3-D). 0° is an axis-aligned corridor; 15°, 30°, 45° are the issue's
    rotated cases (benchmarks/geometry.py).

    Parameters
    ----------
    angle_deg : float
        Azimuth of the direction exit → entrance, degrees.
    dim : {2, 3}

    Returns
    -------
    str
        A scenario that :func:`setsynth.scenario.load_scenario` accepts (3-D needs its 3-D regions).
    """
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim}")
    a, e = np.radians(angle_deg), np.radians(elevation_deg)
    axis = np.array([np.cos(a) * np.cos(e), np.sin(a) * np.cos(e), np.sin(e)])[:dim]
    if dim == 2:
        across = [np.array([-axis[1], axis[0]]) * width / 2]
    else:
        up = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        w = up - (up @ axis) * axis
        w /= np.linalg.norm(w)
        across = [np.cross(w, axis) * width / 2, w * (width if height is None else height) / 2]
    entrance = axis * length
    ends = [-axis * margin, axis * (length + margin)]
    signs = np.array(np.meshgrid(*[[-1, 1]] * len(across))).reshape(len(across), -1).T
    pts = np.array([c + sum(s * v for s, v in zip(sg, across)) for c in ends for sg in signs])
    if dim == 2:                                   # counter-clockwise polygon
        cen = pts.mean(axis=0)
        pts = pts[np.argsort(np.arctan2(pts[:, 1] - cen[1], pts[:, 0] - cen[0]))]
    lo = np.floor(pts.min(axis=0) - 5.0)
    hi = np.ceil(pts.max(axis=0) + 5.0)
    z = [0.0] * dim
    nm = name or f"rot{_num(angle_deg)}".replace(".", "_").replace("-", "m")
    box = ", ".join(["0.5"] * dim)
    vbox = ", ".join(["2.0"] * dim)
    dbox = ", ".join(["0.05"] * dim)
    q = ", ".join(["1"] * (2 * dim))
    r = ", ".join(["10"] * dim)
    region = "[" + ", ".join(_vec(p) for p in pts) + "]"
    return (f"# Corridor-only file: the reference C1 turned by {_num(angle_deg)} degrees "
            f"(setsynth.generate.corridor_scenario).\n"
            f"name: {nm}\n"
            f"model: {{kind: double_integrator, dim: {dim}, Ts: 0.5}}\n"
            f"constraints:\n  input_box: [{box}]\n  velocity_box: [{vbox}]\n"
            f"  arena: {{lower: {_vec(lo)}, upper: {_vec(hi)}}}\n"
            f"disturbance: {{Bd: input, box: [{dbox}]}}\n"
            f"terminal: {{kind: max_rpi, Q: [{q}], R: [{r}]}}\n"
            f"corridors:\n  - name: R\n"
            f"    entrance: {_vec(np.r_[entrance, z])}\n    exit: {_vec(np.r_[np.zeros(dim), z])}\n"
            f"    region: {region}\n    max_sets: 80\n")
