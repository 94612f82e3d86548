"""Checks of the protocol's assumptions before a mission flies (docs/method.md §7.3, (A3)–(A5)).

A scenario that violates one is refused with a one-line :class:`~setsynth.errors.ScenarioError`
(a families file whose Ξ_0 does not have the claimed properties: :class:`~setsynth.errors.StoreError`),
instead of flying a mission the proof does not cover.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection

#: an interior overlap deeper than this (m) counts (touching is allowed: corridor walls touch
#: their region)
OVERLAP = 1e-9


def _hrep(V):
    """H-form (A, b) of the convex hull of points V (k, d), unit rows."""
    h = ConvexHull(V)
    A, b = h.equations[:, :-1], -h.equations[:, -1]
    n = np.linalg.norm(A, axis=1)
    return A / n[:, None], b / n


def overlap_depth(A1, b1, A2, b2) -> float:
    """Radius of the largest ball inside both {A1 p <= b1} and {A2 p <= b2} (<= 0: no interior
    overlap), by one LP."""
    A = np.vstack([A1, A2])
    b = np.concatenate([b1, b2])
    d = A.shape[1]
    res = linprog(np.r_[np.zeros(d), -1.0], A_ub=np.hstack([A, np.linalg.norm(A, axis=1)[:, None]]), b_ub=b,
                  bounds=[(None, None)] * d + [(None, 10.0)], method="highs")
    return float(-res.fun) if res.status == 0 else -np.inf


def may_overlap(lo1, hi1, lo2, hi2) -> bool:
    """Can two sets with these bounding boxes overlap deeper than :data:`OVERLAP`? A ball of radius
    ρ inside both lies inside both boxes, so the boxes then share a slab wider than 2ρ on every
    axis; when they do not, :func:`overlap_depth` is at most OVERLAP and its LP is skipped (the
    start check runs one LP per UAV and obstacle only where this is True: same verdict)."""
    return bool(np.all(np.minimum(hi1, hi2) - np.maximum(lo1, lo2) > 2 * OVERLAP))


def tube_vertices(H0, h0, stored):
    """Vertices of Ξ_0 recomputed from its H-form (Qhull), joined to the stored ones, so that the
    support function used by the rows (C) is that of the true set, not of a possibly short list."""
    H0, h0 = np.asarray(H0, float), np.asarray(h0, float)
    if np.all(h0 > 0):
        hs = HalfspaceIntersection(np.hstack([H0, -h0[:, None]]), np.zeros(H0.shape[1]))
        V = hs.intersections
        V = V[np.all(H0 @ V.T <= h0[:, None] + 1e-9, axis=0)]
        return np.vstack([np.asarray(stored, float), V])
    return np.asarray(stored, float)


def check_tube(tube, path="families file"):
    """(A5) Ξ_0 is RPI for A + BK with disturbance B_dD, K Ξ_0 ⊆ U, velocities in the box."""
    from setsynth.errors import StoreError
    m = tube.m
    V = tube.vertices
    rpi = np.max(tube.H0 @ (tube.AK @ V.T) + tube.h_dist[:, None] - tube.h0[:, None])
    if rpi > 0:
        raise StoreError(f"{path}: /grid/Xi0 is not robust positively invariant (residual {rpi:.3g})")
    u = np.max(np.abs(V @ tube.K.T) - m.u_box)
    if u > 1e-9:
        raise StoreError(f"{path}: /grid/K maps Xi0 outside the input box (by {u:.3g})")
    if m.velocity_box is not None:
        v = np.max(np.abs(V[:, m.dim:]) - m.velocity_box)
        if v > 1e-9:
            raise StoreError(f"{path}: /grid/Xi0 leaves the velocity box (by {v:.3g})")


def check_mission(sc, team) -> None:
    """(A3)–(A4): starts at rest on their references, hold sets apart, inside the arena and clear of
    every obstacle; corridor regions inside the arena and clear of every obstacle's interior;
    the perception radius large enough for the obstacle rows; positions at rest are equilibria."""
    from setsynth.errors import ScenarioError

    def fail(msg, key):
        raise ScenarioError(msg, file=sc.source, key=key)

    d = sc.model.dim
    kinds = getattr(team, "kinds", {None: team})        # heterogeneous teams: every type (docs §7.7)
    for name, k in kinds.items():
        where = "model" if name is None else f"types.{name}.model"
        if not np.array_equal(k.model.A @ k.tube.S, k.tube.S):
            fail("the coordination protocol needs every position at rest to be an equilibrium (A [p; 0] = [p; 0])",
                 where)
        if team.R <= k.shape.radius + k.delta + 1e-6:
            fail(f"must exceed the tube radius plus the reference step ({k.shape.radius + k.delta:.3f} m"
                 f"{'' if name is None else f', type {name}'}): obstacles farther than R are not constrained",
                 "perception.radius")
        if len(kinds) > 1:
            # the pair widths σ_ij(n) = ½(σ_i(n) + σ_j(n)) need every Ξ_0 centrally symmetric (§7.7)
            sym = float(np.max(k.tube.H0 @ (-k.tube.vertices.T) - k.tube.h0[:, None]))
            if sym > 1e-9:
                fail(f"the tube Xi_0{'' if name is None else f' of type {name}'} is not centrally symmetric "
                     f"(by {sym:.3g}): the per-pair widths of docs/method.md 7.7 need it", "grid")
    lo, hi = sc.constraints.arena_lower, sc.constraints.arena_upper
    obs = [_hrep(np.asarray(o, float)) for o in sc.obstacles]
    ob_box = [(np.min(o, axis=0), np.max(o, axis=0)) for o in (np.asarray(o, float) for o in sc.obstacles)]
    ids = sorted(sc.team.start)
    for u in _start_suspects(sc, team, ids, lo, hi, ob_box):     # (the others pass every test below)
        s = np.asarray(sc.team.start[u], float)
        if len(s) > d and np.any(s[d:] != 0):
            fail(f"UAV {u} must start at rest (velocity {s[d:].tolist()}): the protocol's first reference is "
                 f"its start", f"team.start.{u}")
        sh = team.kind(u).shape if hasattr(team, "kind") else team.shape
        H = s[:d] + sh.V
        if np.any(H < lo - 1e-12) or np.any(H > hi + 1e-12):
            fail(f"UAV {u}'s hold set around its start leaves the arena", f"team.start.{u}")
        hlo, hhi = H.min(axis=0), H.max(axis=0)
        cand = [k for k, (olo, ohi) in enumerate(ob_box) if may_overlap(hlo, hhi, olo, ohi)]
        if not cand:
            continue
        Ah, bh = _hrep(H)
        for k in cand:
            A, b = obs[k]
            if overlap_depth(Ah, bh, A, b) > OVERLAP:
                fail(f"UAV {u}'s hold set around its start (its start plus the tube P Xi_0) meets obstacles[{k}]",
                     f"team.start.{u}")
    for c in sc.corridors:
        R = np.asarray(c.region, float)
        if np.any(R < lo - 1e-9) or np.any(R > hi + 1e-9):
            fail(f"corridor {c.name}: its region leaves the arena", "corridors")
        Ar, br = _hrep(R)
        rlo, rhi = R.min(axis=0), R.max(axis=0)
        for k, (A, b) in enumerate(obs):
            # (the LP only where the boxes allow an overlap deeper than OVERLAP: the same verdict)
            if may_overlap(rlo, rhi, *ob_box[k]) and overlap_depth(Ar, br, A, b) > OVERLAP:
                fail(f"corridor {c.name}: its region overlaps obstacles[{k}]", "corridors")
    check_start_pairs(sc, team)


def _start_suspects(sc, team, ids, lo, hi, ob_box) -> list:
    """The UAVs (ids, in order) for which one of :func:`check_mission`'s per-UAV start tests can
    fire: a start not at rest, a hold set leaving the arena, or an obstacle whose box allows an
    overlap (``may_overlap``). Every other UAV passes them all, so the per-UAV tests need to run
    only on these: the same verdict and the same first error.

    Team-wide arrays with the same elementwise operations (``s[:d] + V``, the arena comparisons,
    the hold boxes' minima and maxima, ``may_overlap``'s slab test), one batch per tube shape;
    a start of another length than the position's or the state's is always a suspect.

    Parameters
    ----------
    sc : Scenario     the mission (``team.start``: id -> start (d,) or (n,))
    team : Team       the shapes (``team.kind(u).shape``, else ``team.shape``)
    ids : list[int]   the sorted UAV ids
    lo, hi : (d,)     the arena's bounds
    ob_box : list     every obstacle's (min (d,), max (d,)) box
    """
    d, n = sc.model.dim, sc.model.n
    starts = [np.asarray(sc.team.start[u], float) for u in ids]
    bad = np.array([len(s) not in (d, n) for s in starts], bool)
    long = [k for k, s in enumerate(starts) if len(s) == n and n > d]
    if long:                                        # not at rest: a velocity part that is not 0
        bad[long] |= np.any(np.array([starts[k][d:] for k in long]) != 0, axis=1)
    groups: dict = {}                               # one batch per tube shape (object)
    for k, u in enumerate(ids):
        if not bad[k]:
            sh = team.kind(u).shape if hasattr(team, "kind") else team.shape
            groups.setdefault(id(sh), (sh, []))[1].append(k)
    for sh, rows in groups.values():
        S = np.array([starts[k][:d] for k in rows], float).reshape(len(rows), d)
        H = S[:, None, :] + np.asarray(sh.V)[None]          # (UAVs, vertices, d): each s[:d] + V
        flag = np.any(H < lo - 1e-12, axis=(1, 2)) | np.any(H > hi + 1e-12, axis=(1, 2))
        hlo, hhi = H.min(axis=1), H.max(axis=1)
        for olo, ohi in ob_box:
            flag |= np.all(np.minimum(hhi, ohi) - np.maximum(hlo, olo) > 2 * OVERLAP, axis=1)
        bad[np.asarray(rows)[flag]] = True
    return [ids[k] for k in np.flatnonzero(bad).tolist()]


def check_start_pairs(sc, team) -> None:
    """(A3), the pairs: every two start hold sets at least α_min apart (``team.starts``, ``team.shape``)."""
    from setsynth.errors import ScenarioError

    from .safety import Evidence
    ids = sorted(sc.team.start)
    sh = team.shape
    # only pairs closer than σ_max + α_min can fail (the Euclidean direction certifies the others):
    # the same verdict in O(L log L + pairs) instead of all L² pairs. Heterogeneous teams: each
    # pair's own shape, and the largest pair diameter (the team shape's diameter bounds it)
    if getattr(team, "heterogeneous", False):
        ev = Evidence(ids, team.starts, sh, sh.diameter + sc.alpha_min, pair_shape=team.pair_shape_of)
    else:
        ev = Evidence(ids, team.starts, sh, sh.diameter + sc.alpha_min)
    for (a, b), (bound, _, _) in ev.last.items():
        if bound < sc.alpha_min:
            raise ScenarioError(f"UAVs {ids[a]} and {ids[b]} start too close for the certified protocol: their "
                                f"hold sets are {bound:.3f} m apart, alpha_min is {sc.alpha_min} m (move the starts "
                                f"apart or make grid.position_box smaller)", file=sc.source, key="team.start")
