"""Mission metrics, recomputed from the logged states and inputs only (never the agents' beliefs)."""
from __future__ import annotations

import numpy as np


def polygon_depth(poly, P):
    """Penetration depth of points P (k, 2) into a convex CCW polygon (0 outside)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    e = b - a
    nrm = np.column_stack([e[:, 1], -e[:, 0]]) / np.linalg.norm(e, axis=1)[:, None]   # outward normals
    s = P @ nrm.T - np.sum(nrm * a, axis=1)         # signed distances to the edge lines
    depth = -np.max(s, axis=1)           # > 0 inside
    return np.maximum(depth, 0.0)


def compute_metrics(run, corridors=None) -> dict:
    sc = run.scenario
    X, U = run.state, run.input
    d = sc.model.dim
    P = X[:, :, :d]
    T, L = P.shape[:2]
    I, J = np.triu_indices(L, 1)
    dist = np.linalg.norm(P[:, I] - P[:, J], axis=2)
    min_pair = float(dist.min()) if dist.size else np.inf
    uv = float(np.max(np.abs(U) - sc.constraints.input_box)) if U.size else -np.inf
    vv = float(np.max(np.abs(X[:, :, d:]) - sc.constraints.velocity_box))
    av = float(max(np.max(P - sc.constraints.arena_upper), np.max(sc.constraints.arena_lower - P)))
    pen = 0.0
    flat = P.reshape(-1, d)
    for ob in sc.obstacles:
        pen = max(pen, float(np.max(polygon_depth(np.asarray(ob), flat))))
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
    st = run.solve_times.ravel() if run.solve_times.size else np.zeros(1)
    tol = 1e-9
    m = {
        "min_pairwise_distance": min_pair,
        "max_input_violation": max(uv, 0.0),
        "max_state_violation": max(vv, av, 0.0),
        "obstacle_penetration": pen,
        "infeasible_solves": kinds.count("infeasible"),
        "fallbacks": kinds.count("fallback") + kinds.count("fallback_dmpc"),
        "fallbacks_dmpc": kinds.count("fallback_dmpc"),
        "goal_reached": bool(gerr <= 1.0),
        "goal_error": gerr,
        "mission_time": float(run.time[-1]),
        "solve_time_p50": float(np.percentile(st, 50)),
        "solve_time_p99": float(np.percentile(st, 99)),
        "complete": bool(every_crossed and in_grid),
    }
    m["safe"] = bool(min_pair >= sc.alpha_min and m["max_input_violation"] <= tol
                     and m["max_state_violation"] <= tol and pen <= tol)
    return m
