"""Mission metrics, recomputed from the logged states and inputs only (never the agents' beliefs)."""
from __future__ import annotations

import numpy as np

from setsynth.formation import right_of

from .separation import rowdot


def polygon_depth(poly, P):
    """Penetration depth of points P (k, 2) into a convex CCW polygon (0 outside); in 3-D (k, 3)
    into the convex hull of the obstacle's points."""
    if np.asarray(poly).shape[1] == 3:
        from .obstacles import depth
        return depth(poly, P)
    a, b = poly, np.roll(poly, -1, axis=0)
    e = b - a
    nrm = np.column_stack([e[:, 1], -e[:, 0]]) / np.linalg.norm(e, axis=1)[:, None]   # outward normals
    s = P @ nrm.T - np.sum(nrm * a, axis=1)         # signed distances to the edge lines
    depth = -np.max(s, axis=1)           # > 0 inside
    return np.maximum(depth, 0.0)


def formation_errors(x, level, pre, lat, heading, ids, sc, spacing, box=None):
    """Per UAV (L,): the leader's full-state distance to x_f, a follower's position distance to its
    grid slot (its predecessor's position plus the slot offset in its heading frame,
    ``spacing · (Δlateral · right − Δlevel · heading)``, docs §5 "Formation"; clipped to
    ``box`` = (lo, hi), the arena shrunk by the tube's extent)."""
    d = sc.model.dim
    row = {u: k for k, u in enumerate(ids)}
    err = np.full(len(ids), np.inf)
    for k in range(len(ids)):
        if level[k] == 1:
            err[k] = float(np.linalg.norm(x[k] - sc.team.goal))
        elif level[k] > 1 and pre[k] in row:
            q = row[int(pre[k])]
            h = heading[k]
            rise = float(level[k] - level[q])               # 1, or 0: a predecessor in the same level
            slot = x[q, :d] + spacing * ((lat[k] - lat[q]) * right_of(h) - rise * h)
            if box is not None:
                slot = np.clip(slot, box[0], box[1])
            err[k] = float(np.linalg.norm(x[k, :d] - slot))
    return err


def tube_box(sc, V):
    """The references' feasible box: the arena shrunk by the extent of the tube vertices V (k, d)."""
    d = sc.model.dim
    P = np.asarray(V)[:, :d]
    return sc.constraints.arena_lower - P.min(axis=0), sc.constraints.arena_upper - P.max(axis=0)


def formation_ok(x, level, pre, lat, heading, ids, sc, spacing, box=None, tol: float = 1.0,
                 vmax: float = 0.2, err=None) -> bool:
    """The mission's end (issue 8): the leader in B(x_f, 1), every follower within 1 m of its slot,
    every speed <= 0.2 m/s. ``err``: :func:`formation_errors` of the same arguments, if known (else
    computed — only when the cheap tests, one leader and the speeds, pass)."""
    d = sc.model.dim
    if np.sum(level == 1) != 1 or not np.all(np.linalg.norm(x[:, d:], axis=1) <= vmax):
        return False
    if err is None:
        err = formation_errors(x, level, pre, lat, heading, ids, sc, spacing, box)
    return bool(np.all(err <= tol))


def min_pairwise_distance(P) -> float:
    """The smallest distance between two UAVs over all steps: P (T, L, d) -> float (inf if L < 2).

    NaN if a position is not finite (NaN or ±inf, a run that blew up): a run is never reported
    safe on a distance that was not computed (``compute_metrics``: NaN >= α_min is false).

    A k-d tree per step (nearest other UAV of every UAV): O(T L log L), no (T, L²) pair array; small
    teams (L <= 32) all pairs at once, steps in blocks (the same distances: squared differences
    summed in axis order, then the root)."""
    from scipy.spatial import cKDTree
    P = np.asarray(P, float)
    T, L = P.shape[:2]
    if L < 2:
        return np.inf
    if not np.isfinite(P).all():
        return np.nan
    if L <= 32:
        best = np.inf
        iu = np.triu_indices(L, 1)
        step = max(1, 200_000 // (L * L))
        for a in range(0, T, step):
            D = P[a:a + step, iu[0]] - P[a:a + step, iu[1]]          # (t, pairs, d)
            s = rowdot(D, D)                                         # squared, in axis order
            if s.size:
                best = min(best, float(np.sqrt(s.min())))
        return best
    return float(min(cKDTree(p).query(p, k=2)[0][:, 1].min() for p in P))


def _worst(*v) -> float:
    """The largest of the values, NaN if one is NaN (Python's ``max`` keeps whichever comes first)."""
    return float("nan") if any(x != x for x in v) else float(max(v))


def _rows_of(ids, u) -> np.ndarray:
    """Rows (k,) of the ids ``u`` (k,) in the sorted id list ``ids``; an id not in it is an error
    (KeyError). A lookup table when the ids are small non-negative integers, else a binary search."""
    ids = np.asarray(ids, np.int64)
    u = np.asarray(u, np.int64)
    if not len(u):
        return np.zeros(0, np.int64)
    if len(ids) and ids[0] >= 0 and ids[-1] <= 4 * len(ids) + 1024:
        table = np.full(int(ids[-1]) + 2, -1, np.int64)
        table[ids] = np.arange(len(ids))
        r = table[np.clip(u, -1, len(table) - 1)]
        if np.any(r < 0):
            raise KeyError(int(u[r < 0][0]))
        return r
    r = np.minimum(np.searchsorted(ids, u), max(len(ids) - 1, 0))
    if not len(ids) or np.any(ids[r] != u):
        raise KeyError(int(u[ids[r] != u][0]) if len(ids) else int(u[0]))
    return r


def realised_distances(X, d: int, ti, a, b) -> np.ndarray:
    """``‖p_a(t) − p_b(t)‖`` of the rows ``a``, ``b`` at the steps ``ti``: (k,), the bits of
    ``rownorm(P[ti, a] − P[ti, b])`` with ``P = X[:, :, :d]`` (and of ``np.linalg.norm(·, axis=1)``).

    One flat index per entry and one 1-D gather per axis (``take`` of a contiguous copy of the
    axis) instead of two-array fancy indexing into (T, L, d): the same operands, then the same
    squared differences summed in axis order and the root (docs/method.md §7.8; test).

    Parameters
    ----------
    X : ndarray (T, L, n)   logged states (positions first)
    d : int                 position dimension
    ti, a, b : ndarray (k,) integer steps and rows, inside the array
    """
    X = np.asarray(X)
    T, L = X.shape[:2]
    base = np.asarray(ti, np.int64) * L
    ia, ib = base + np.asarray(a, np.int64), base + np.asarray(b, np.int64)
    s = None
    for c in range(d):
        xc = np.ascontiguousarray(X[:, :, c]).reshape(-1)
        dc = np.asarray(xc.take(ia) - xc.take(ib), float)     # (the difference in X's type, as before)
        if s is None:
            s = dc * dc
        else:
            s += dc * dc
    return np.sqrt(s) if s is not None else np.zeros(len(ia))


def compute_metrics(run, corridors=None) -> dict:
    sc = run.scenario
    X, U = run.state, run.input
    d = sc.model.dim
    P = X[:, :, :d]
    T, L = P.shape[:2]
    min_pair = min_pairwise_distance(P)
    _, ubox, vbox = sc.uav_boxes()           # each UAV's own boxes (heterogeneous teams: its type's)
    uv = float(np.max(np.abs(U) - ubox[None])) if U.size else -np.inf
    vv = float(np.max(np.abs(X[:, :, d:]) - vbox[None]))
    av = float(max(np.max(P - sc.constraints.arena_upper), np.max(sc.constraints.arena_lower - P)))
    pen = 0.0
    flat = P.reshape(-1, d)
    for ob in sc.obstacles:
        pen = _worst(pen, float(np.max(polygon_depth(np.asarray(ob), flat))))
    kinds = [e[2] for e in run.events]
    # the leader at the end: the level-1 UAV
    last_level = run.level[-1]
    leaders = np.where(last_level == 1)[0]
    goal = sc.team.goal
    if leaders.size:
        gerr = float(np.linalg.norm(X[-1, leaders[0]] - goal))
    else:
        gerr = float(np.min(np.linalg.norm(X[-1] - goal, axis=1)))
    crossed = {}
    for e in run.events:
        if e[2] == "disaggregate":
            crossed.setdefault(e[1], set()).add(e[3])
    aggregated = {}
    for e in run.events:
        if e[2] == "aggregate":
            aggregated.setdefault(e[1], set()).add(e[3])
    names = {c.name for c in sc.corridors}
    ids = sorted(sc.team.start)
    every_crossed = all(crossed.get(i, set()) == names and aggregated.get(i, set()) == names for i in ids)
    in_grid = bool(np.all(np.isin(run.mode[-1], (0, 3))))   # grid or done
    spacing = run.protocol.get("spacing", sc.team.spacing) if getattr(run, "protocol", None) else sc.team.spacing
    if getattr(run, "predecessor", None) is not None:
        box = tube_box(sc, run.protocol["tube_vertices"]) if "tube_vertices" in run.protocol else None
        ferr = formation_errors(X[-1], run.level[-1], run.predecessor[-1], run.lateral[-1], run.heading[-1], ids,
                                sc, spacing, box)
        in_formation = formation_ok(X[-1], run.level[-1], run.predecessor[-1], run.lateral[-1], run.heading[-1],
                                    ids, sc, spacing, box, err=ferr)
    else:
        ferr, in_formation = np.full(L, np.inf), False
    st = run.solve_times.ravel() if run.solve_times.size else np.zeros(1)
    tol = 1e-9
    m = {
        "min_pairwise_distance": min_pair,
        "max_input_violation": _worst(uv, 0.0),
        "max_state_violation": _worst(vv, av, 0.0),
        "obstacle_penetration": pen,
        "infeasible_solves": kinds.count("infeasible"),
        "fallbacks": kinds.count("hold") + kinds.count("fallback_governor") + kinds.count("fallback_dmpc"),
        "fallbacks_hold": kinds.count("hold"),
        "fallbacks_governor": kinds.count("fallback_governor"),
        "fallbacks_dmpc": kinds.count("fallback_dmpc"),
        "formation_error_max": float(np.max(ferr)) if len(ferr) else np.inf,
        "goal_reached": bool(gerr <= 1.0),
        "goal_error": gerr,
        "mission_time": float(run.time[-1]),
        "solve_time_p50": float(np.percentile(st, 50)),
        "solve_time_p99": float(np.percentile(st, 99)),
        "complete": bool(every_crossed and in_grid and in_formation),
    }
    sf = getattr(run, "safety", None)
    if sf is not None and len(sf):
        m["safety_bound_min"] = float(np.min(sf["bound"]))
        # realised distance at t+1 against the bound recorded at t
        ti = sf["t"] + 1
        ok = ti < T
        a, b = _rows_of(ids, sf["uav_i"]), _rows_of(ids, sf["uav_j"])
        real = realised_distances(X, d, ti[ok], a[ok], b[ok])     # (np.linalg.norm(·, axis=1)'s bits)
        m["safety_bound_slack_min"] = float(np.min(real - sf["bound"][ok])) if ok.any() else np.inf
    else:
        m["safety_bound_min"], m["safety_bound_slack_min"] = np.inf, np.inf
    m["safe"] = bool(min_pair >= sc.alpha_min and m["max_input_violation"] <= tol
                     and m["max_state_violation"] <= tol and pen <= tol)
    return m
