"""The mission figure (matplotlib, an optional extra): the analogue of the paper's Fig. 3.

The figure has a map (obstacles, corridor regions, position projections of the sets T_j,
entrance and exit, the goal, the paths with time ticks, the start and the final formation) and,
on the time axis: the mode of every UAV (grid, approach, platoon, …), the set index j(t) of the
platoon UAVs (when a platoon was formed) and the distances (linear, with α_min). A 3-D mission
(``model.dim: 3``) gets three orthographic views instead of the map: the top view x–y, the front
view x–z below it and the side view z–y beside it (the sets and obstacles as their projections
onto each plane).

Only these fields of a run are used: ``scenario, time, state, mode, set_index, level, events,
metrics``; ``level``, ``set_index``, ``events`` and ``metrics`` may be missing.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

#: fixed colours of the modes known today; any other mode gets a colour from ``_SPARE``
MODE_COLORS = {"grid": "#4c72b0", "approach": "#dd8452", "platoon": "#55a868", "depart": "#8172b3",
               "exit": "#c44e52", "done": "#b0b0b0"}
_SPARE = ("#da8bc3", "#937860", "#ccb974", "#64b5cd", "#8c8c8c", "#e5ae38")
OBSTACLE_COLOR = "0.45"
REGION_COLOR = "#cde8d0"
SET_COLOR = "#1b7837"
MAX_LABELLED = 12          # above this many UAVs: no per-UAV labels or legends


# ----------------------------------------------------------------------------- run fields
def mode_names(run) -> dict:
    """Code -> mode name, from the run (``mode_labels``) or the runtime's ``MODES`` table."""
    labels = getattr(run, "mode_labels", None)
    if labels:
        return {int(k): str(v) for k, v in dict(labels).items()}
    try:
        from .messages import MODES
    except ImportError:
        from .simulator import MODES
    return {int(v): str(k) for k, v in MODES.items()}


def mode_palette(names: dict) -> dict:
    """Code -> colour: the fixed colour of a known mode, a spare colour for any other."""
    spare = iter(_SPARE * 4)
    return {c: MODE_COLORS.get(n) or next(spare) for c, n in sorted(names.items())}


def uav_ids(run) -> list:
    start = getattr(run.scenario.team, "start", None) or {}
    ids = sorted(start)
    return ids if len(ids) == run.state.shape[1] else list(range(1, run.state.shape[1] + 1))


def uav_colors(L: int):
    """One colour per UAV: tab10 for up to ten, else a continuous map over the UAV order."""
    from matplotlib import colormaps
    if L <= 10:
        return colormaps["tab10"](np.arange(L) % 10)
    return colormaps["viridis"](np.linspace(0.0, 0.92, L))


def levels_at(run, k: int) -> np.ndarray:
    """Grid level of every UAV at step k (0 in the platoon); from the scenario if not logged."""
    lev = getattr(run, "level", None)
    if lev is not None and len(lev) > k:
        return np.asarray(lev[k])
    out = np.zeros(run.state.shape[1], int)
    ids = uav_ids(run)
    for li, members in enumerate(run.scenario.team.levels):
        for u in members:
            if u in ids:
                out[ids.index(u)] = li + 1
    return out


def formation_links(P: np.ndarray, levels: np.ndarray, max_length: float = np.inf, pre=None, ids=None) -> list:
    """Segments linking each UAV of level l >= 2 to its predecessor: the logged one (``pre``, by id:
    in the level above, or in its own level — docs/method.md §5, "Formation"), else (a run file
    without the topology) its nearest UAV of level l − 1.

    A UAV farther than ``max_length`` from its predecessor is not (yet) in formation and gets no link.

    Parameters
    ----------
    P : ndarray, shape (L, 2)
        Positions.
    levels : ndarray, shape (L,)
        Grid level per UAV (0: not in the grid, not linked).
    max_length : float
    pre : ndarray, shape (L,), optional
        Predecessor id per UAV (0: none), with ``ids`` (L,) the UAV id of every row.

    Returns
    -------
    list of ndarray, shape (2, 2)
    """
    segs = []
    row = {int(u): k for k, u in enumerate(ids)} if pre is not None else None
    for k in np.where(levels >= 2)[0]:
        if row is not None:
            q = row.get(int(pre[k]))
            if q is not None and levels[q] >= 1 and np.linalg.norm(P[q] - P[k]) <= max_length:
                segs.append(np.array([P[k], P[q]]))
            continue
        prev = np.where(levels == levels[k] - 1)[0]
        if prev.size:
            dist = np.linalg.norm(P[prev] - P[k], axis=1)
            if dist.min() <= max_length:
                segs.append(np.array([P[k], P[prev[np.argmin(dist)]]]))
    return segs


def distances(P: np.ndarray):
    """Minimum pairwise and per-UAV nearest-neighbour distance over time.

    Parameters
    ----------
    P : ndarray, shape (T, L, d)

    Returns
    -------
    dmin : ndarray, shape (T,)
        ``inf`` for a single UAV.
    nn : ndarray, shape (T, L)
    """
    T, L = P.shape[:2]
    if L < 2:
        return np.full(T, np.inf), np.full((T, L), np.inf)
    nn = np.empty((T, L))
    for t in range(T):                         # (L, L) per step: fine up to a few hundred UAVs
        D = np.linalg.norm(P[t, :, None] - P[t, None], axis=2)
        np.fill_diagonal(D, np.inf)
        nn[t] = D.min(axis=1)
    return nn.min(axis=1), nn


# ----------------------------------------------------------------------------- geometry
_PROJ: dict = {}


def position_projection(H, h, dims=(0, 1), tol=None):
    """Vertices of the projection of ``{x : H x <= h}`` onto the coordinates ``dims``.

    The vertices of the polytope come from Qhull's halfspace intersection about its Chebyshev
    centre (an LP), then the 2-D convex hull of their ``dims`` coordinates. No cddlib.

    Parameters
    ----------
    H : ndarray, shape (m, n)
    h : ndarray, shape (m,)
    dims : tuple of int, length 2
    tol : setsynth.tolerance.Tolerance, optional

    Returns
    -------
    ndarray, shape (k, 2)
        Counter-clockwise vertices, or None when the polytope is empty, flat or unbounded.
    """
    from scipy.optimize import linprog
    from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

    from setsynth.tolerance import get_tolerance
    tol = get_tolerance(tol)
    H, h = np.asarray(H, float), np.asarray(h, float)
    n = H.shape[1]
    nrm = np.linalg.norm(H, axis=1)
    res = linprog(np.r_[np.zeros(n), -1.0], A_ub=np.hstack([H, nrm[:, None]]), b_ub=h,
                  bounds=[(None, None)] * n + [(0, None)], method="highs")
    if res.status != 0 or res.x[n] <= tol.ztol:
        return None
    try:
        V = HalfspaceIntersection(np.hstack([H, -h[:, None]]), res.x[:n]).intersections[:, list(dims)]
        return V[ConvexHull(V).vertices]
    except (QhullError, ValueError):
        return None


def set_outline(corridor, j: int, dims=(0, 1)):
    """Projection of the j-th set of a corridor family onto the coordinates ``dims`` (default the
    positions x, y), cached per (corridor, j, dims)."""
    H, h = corridor.sets[j]
    key = (corridor.name, j, tuple(dims), H.shape, hash(np.asarray(h).tobytes()))
    if key not in _PROJ:
        _PROJ[key] = position_projection(H, h, tuple(dims))
    return _PROJ[key]


def polygon_of(A, b, dims=(0, 1)):
    """CCW vertices of a 2-D polygon ``{p : A p <= b}`` (bounded, non-empty); of a 3-D polyhedron's
    projection onto ``dims``.

    Parameters
    ----------
    A : ndarray, shape (m, 2) or (m, 3)
    b : ndarray, shape (m,)
    dims : tuple of int, length 2

    Returns
    -------
    ndarray, shape (k, 2)
    """
    return position_projection(A, b, tuple(dims))


def obstacle_polygon(ob, dims=(0, 1)):
    """An obstacle's outline in a coordinate plane (default x–y): the convex hull of its points'
    coordinates ``dims``, (k, 2)."""
    from scipy.spatial import ConvexHull
    V = np.asarray(ob, float)[:, list(dims)]
    return V[ConvexHull(V).vertices]


#: axis names of the position coordinates
AXES = ("x", "y", "z")


def corridor_at(corridors, ci):
    """The corridor logged as index ``ci`` (``CorridorData.index``, else its list position), or None."""
    ci = int(ci)
    for c in corridors:
        if getattr(c, "index", None) == ci:
            return c
    return corridors[ci] if 0 <= ci < len(corridors) else None


def check_output(path, suffixes=None) -> Path:
    """The output path, after checking its folder exists (and its suffix, when given).

    Raises
    ------
    FileNotFoundError
        The folder of ``path`` does not exist.
    ValueError
        The suffix is not one of ``suffixes``.
    """
    p = Path(path)
    if suffixes is not None and p.suffix.lower() not in suffixes:
        raise ValueError(f"{path}: expected a {' or '.join(suffixes)} file, got suffix {p.suffix or '(none)'!r}")
    if not p.parent.is_dir():
        raise FileNotFoundError(f"{path}: the folder {str(p.parent)!r} does not exist")
    return p


# ----------------------------------------------------------------------------- map
def draw_background(ax, run, corridors, sets="few", dims=(0, 1), labels=True):
    """Arena, obstacles, corridor regions, set outlines, entrances, exits and the goal.

    ``sets``: "few" (T_0 and a few T_j), "terminal" (T_0 only) or "none". ``dims``: the position
    coordinates shown (horizontal, vertical); in 3-D every set is drawn as its projection onto them
    (overlapping obstacles then show darker). ``labels``: the corridor names.
    Returns a list of legend handles.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Polygon
    sc = run.scenario
    dims = list(dims)
    lo, hi = np.asarray(sc.constraints.arena_lower)[dims], np.asarray(sc.constraints.arena_upper)[dims]
    ax.add_patch(Polygon([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]], fill=False,
                         lw=1.0, ec="k", zorder=1))
    # 3-D: stacked projections show darker, outlines show the windows between the pieces of a wall
    alpha, ec = (0.85, "none") if sc.model.dim == 2 else (0.3, "0.25")
    for ob in sc.obstacles:
        ax.add_patch(Polygon(obstacle_polygon(ob, dims), fc=OBSTACLE_COLOR, ec=ec, lw=0.5, alpha=alpha, zorder=1))
    handles = [Patch(fc=OBSTACLE_COLOR, alpha=0.85, label="obstacle")]
    if corridors:
        handles.append(Patch(fc=REGION_COLOR, ec=SET_COLOR, lw=0.5, label="corridor region $O_{free}$"))
    drew_j = False
    for c in corridors:
        V = polygon_of(*c.region, dims)
        if V is not None:
            ax.add_patch(Polygon(V, fc=REGION_COLOR, ec=SET_COLOR, lw=0.5, zorder=1.5))
        N = len(c.sets) - 1
        if sets == "few" and N > 0:
            for j in sorted(set(np.linspace(N, 0, 5).round().astype(int)) - {0}):
                V = set_outline(c, j, dims)
                if V is not None:
                    ax.add_patch(Polygon(V, fill=False, ec=SET_COLOR, lw=0.6, ls=(0, (3, 2)), alpha=0.8, zorder=2))
                    drew_j = True
        if sets != "none":
            V = set_outline(c, 0, dims)
            if V is not None:
                ax.add_patch(Polygon(V, fc=SET_COLOR, ec=SET_COLOR, alpha=0.35, lw=1.0, zorder=2))
        ent, ext = np.asarray(c.entrance, float)[dims], np.asarray(c.exit, float)[dims]
        ax.plot(*ent, marker="^", color=SET_COLOR, mec="k", mew=0.6, ms=8, ls="none", zorder=6)
        ax.plot(*ext, marker="v", color="w", mec=SET_COLOR, mew=1.5, ms=8, ls="none", zorder=6)
        if not labels:
            continue
        mid = (ent + ext) / 2
        ax_ = np.asarray(getattr(c, "axis", None) if getattr(c, "axis", None) is not None else [1.0, 0.0, 0.0],
                         float)[dims]
        side = (np.array([ax_[1], -ax_[0]]) / np.linalg.norm(ax_) if np.linalg.norm(ax_) > 1e-9
                else np.array([1.0, 0.0]))                                     # right of the axis
        ax.annotate(c.name, mid, xytext=tuple(14 * side), textcoords="offset points", color=SET_COLOR,
                    fontsize=9, fontweight="bold", ha="center", va="center", zorder=7,
                    bbox=dict(boxstyle="round,pad=0.15", fc="w", ec="none", alpha=0.8))
    if sets != "none" and corridors:
        handles.append(Patch(fc=SET_COLOR, alpha=0.35, ec=SET_COLOR, label="terminal set $T_0$ (position)"))
    if drew_j:
        handles.append(Line2D([], [], color=SET_COLOR, lw=0.8, ls=(0, (3, 2)), label="sets $T_j$ (a few)"))
    if corridors:
        handles += [Line2D([], [], marker="^", color=SET_COLOR, mec="k", mew=0.6, ms=8, ls="none", label="entrance"),
                    Line2D([], [], marker="v", color="w", mec=SET_COLOR, mew=1.5, ms=8, ls="none", label="exit")]
    goal = np.asarray(sc.team.goal)[dims]
    ax.plot(*goal, marker="*", color="#d62728", mec="k", mew=0.5, ms=15, ls="none", zorder=6.8)
    handles.append(Line2D([], [], marker="*", color="#d62728", mec="k", mew=0.5, ms=13, ls="none",
                          label="goal (leader)"))
    ax.set_xlim(lo[0] - 1, hi[0] + 1)
    ax.set_ylim(lo[1] - 1, hi[1] + 1)
    ax.set_aspect("equal")
    ax.set_xlabel(f"$p_{AXES[dims[0]]}$ [m]")
    ax.set_ylabel(f"$p_{AXES[dims[1]]}$ [m]")
    return handles


def _time_ticks(ax, run, colors, every=10.0, label_every=50.0, dims=(0, 1), labels=True):
    """Dots every ``every`` seconds on each path; a few labelled times, none overlapping."""
    t, P = run.time, run.state[:, :, list(dims)]
    L = P.shape[1]
    Ts = float(t[1] - t[0]) if len(t) > 1 else 1.0
    step = max(1, int(round(every / Ts)))
    idx = np.arange(step, len(t), step)
    if idx.size == 0:
        return
    ms = 3.0 if L <= MAX_LABELLED else 1.2
    for k in range(L):
        ax.plot(P[idx, k, 0], P[idx, k, 1], "o", ms=ms, mfc=colors[k], mec="w", mew=0.4, ls="none", zorder=5)
    if not labels:
        return
    # labels: the greedy pass keeps a label only if it is far (in points) from every kept one
    lstep = max(1, int(round(label_every / Ts)))
    trans = ax.transData
    kept = []
    who = range(L) if L <= MAX_LABELLED else range(0, L, max(1, L // 6))   # a few UAVs of a large team
    for i in range(lstep, len(t), lstep):
        for k in who:
            xy = trans.transform(P[i, k])
            if all(np.hypot(*(xy - q)) > 40 for q in kept):
                kept.append(xy)
                ax.annotate(f"{t[i]:.0f} s", P[i, k], xytext=(4, -3), textcoords="offset points", fontsize=7,
                            color=colors[k], zorder=9,
                            bbox=dict(boxstyle="round,pad=0.1", fc="w", ec="none", alpha=0.7))


def draw_paths(ax, run, colors, dims=(0, 1), detail=True):
    """Paths coloured by UAV with time ticks, start and final formations, projected onto the
    position coordinates ``dims``. ``detail``: time labels, formation links and UAV numbers (the
    main view). Returns legend handles."""
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D
    P = run.state[:, :, list(dims)]
    L = P.shape[1]
    many = L > MAX_LABELLED
    # widest first: where paths coincide (single file in a corridor) they show as nested stripes
    widths = np.full(L, 0.6) if many else 1.0 + 2.6 * (L - 1 - np.arange(L)) / max(L - 1, 1)
    for k in range(L):
        ax.plot(P[:, k, 0], P[:, k, 1], color=colors[k], lw=widths[k], alpha=0.8 if many else 1.0,
                zorder=4, solid_capstyle="round")
    _time_ticks(ax, run, colors, dims=dims, labels=detail)
    reach = 3.0 * float(getattr(run.scenario.team, "spacing", 2.0) or 2.0)     # a grid link is ~√2 spacing
    links = ((0, dict(colors="0.4", lw=0.7, linestyles=(0, (2, 2)))), (-1, dict(colors="k", lw=0.9)))
    for k_step, style in links if detail else ():
        row = k_step if k_step >= 0 else len(P) - 1
        pre = getattr(run, "predecessor", None)
        pre = np.asarray(pre[row]) if pre is not None and len(pre) > row else None
        segs = formation_links(P[k_step], levels_at(run, row), reach, pre, uav_ids(run))
        if segs:
            ax.add_collection(LineCollection(segs, zorder=5.5, **style))
    ms = 4 if many else 6
    ax.scatter(P[0, :, 0], P[0, :, 1], s=ms ** 2, c=colors, edgecolors="k", linewidths=0.5, marker="o", zorder=7)
    ax.scatter(P[-1, :, 0], P[-1, :, 1], s=(ms + 1) ** 2, c=colors, edgecolors="k", linewidths=0.8, marker="s",
               zorder=7)
    if not many and detail:
        for k, uid in enumerate(uav_ids(run)):
            ax.annotate(str(uid), P[0, k], xytext=(0, -10), textcoords="offset points", ha="center", fontsize=7,
                        color=colors[k], fontweight="bold")
    marks = []
    ids = uav_ids(run)
    Ts = run.scenario.model.Ts
    for kind, mk, label in (("aggregate", "P", "joins platoon"), ("disaggregate", "X", "leaves platoon")):
        pts = [P[min(int(round(e[0] / Ts)), len(P) - 1), ids.index(e[1])] for e in (getattr(run, "events", None) or [])
               if e[2] == kind and e[1] in ids]
        if pts:
            pts = np.array(pts)
            ax.plot(pts[:, 0], pts[:, 1], mk, mfc="w", mec="k", mew=0.7, ms=5 if many else 6, ls="none", zorder=7.5)
            marks.append(Line2D([], [], marker=mk, mfc="w", mec="k", mew=0.7, ms=6, ls="none", label=label))
    gray = "0.5"
    return [Line2D([], [], color=gray, lw=1.3, marker="o", ms=3, mfc=gray, mec="w",
                   label="path (colour: UAV), dot every 10 s"),
            Line2D([], [], marker="o", color="w", mfc=gray, mec="k", ms=6, ls=(0, (2, 2)), label="start"),
            Line2D([], [], marker="s", color="k", mfc=gray, mec="k", ms=6, lw=0.9, label="final formation")] + marks


# ----------------------------------------------------------------------------- time panels
def draw_modes(ax, run, names, palette, cursor=None):
    """Mode of every UAV over time as coloured bars (rows: UAVs). Returns legend handles."""
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch
    M = np.asarray(run.mode).astype(int)
    codes = sorted(set(np.unique(M)) | set(names))
    lut = {c: i for i, c in enumerate(codes)}
    img = np.vectorize(lut.get)(M.T)
    cols = [palette.get(c, "#000000") if c in names else "#000000" for c in codes]
    cmap = ListedColormap(cols)
    t = run.time
    Ts = float(t[1] - t[0]) if len(t) > 1 else 1.0
    L = M.shape[1]
    ax.imshow(img, aspect="auto", interpolation="nearest", cmap=cmap,
              norm=BoundaryNorm(np.arange(len(codes) + 1) - 0.5, len(codes)),
              extent=(t[0] - Ts / 2, t[-1] + Ts / 2, L + 0.5, 0.5))
    ids = uav_ids(run)
    if L <= MAX_LABELLED:
        ax.set_yticks(np.arange(1, L + 1), [str(u) for u in ids])
    ax.set_ylabel("UAV")
    present = set(np.unique(M))
    return [Patch(fc=palette.get(c, "#000000"), label=names.get(c, f"mode {c}")) for c in codes if c in present]


def draw_set_index(ax, run, colors, corridors):
    """j(t) of the platoon UAVs (NaN outside the platoon), labelled with the corridor."""
    J = np.asarray(run.set_index, float).copy()
    J[J < 0] = np.nan
    t = run.time
    L = J.shape[1]
    many = L > MAX_LABELLED
    cor = getattr(run, "corridor", None)
    labels = []
    for k in range(L):
        ax.plot(t, J[:, k], color=colors[k], lw=0.7 if many else 1.3, drawstyle="steps-post")
        if many or cor is None:
            continue
        on = ~np.isnan(J[:, k])
        for s in np.where(on & ~np.r_[False, on[:-1]])[0]:
            c = corridor_at(corridors, cor[s, k])
            if c is not None:
                labels.append((t[s], J[s, k], c.name, colors[k]))
    last = -np.inf
    gap = 0.03 * (t[-1] - t[0]) if len(t) > 1 else 0.0
    row = 0
    for ts, js, name, col in sorted(labels, key=lambda x: x[0]):   # stagger labels that would touch
        row = 1 - row if ts - last < gap else 0
        last = ts
        ax.annotate(name, (ts, js), xytext=(0, 3 + 9 * row), textcoords="offset points", fontsize=6.5,
                    ha="center", va="bottom", color=col)
    top = np.nanmax(J) if np.any(~np.isnan(J)) else 1
    ax.set_ylim(-0.8, top * 1.25 + 1.5)
    ax.set_ylabel("set index $j(t)$")
    ax.grid(alpha=0.3)


def draw_distances(ax, run, colors, dmin=None, nn=None):
    """Minimum pairwise distance, per-UAV nearest-neighbour distance, α_min (linear axis)."""
    sc = run.scenario
    t = run.time
    if dmin is None:
        dmin, nn = distances(run.state[:, :, : sc.model.dim])
    L = nn.shape[1]
    if L > MAX_LABELLED:
        lo, med, hi = np.percentile(nn, [10, 50, 90], axis=1)
        ax.fill_between(t, lo, hi, color="0.8", lw=0, label="nearest neighbour, 10–90 %")
        ax.plot(t, med, color="0.5", lw=0.8, label="nearest neighbour, median")
    elif L > 1:
        for k in range(L):
            ax.plot(t, nn[:, k], color=colors[k], lw=0.6, alpha=0.6)
        ax.plot([], [], color="0.5", lw=0.6, label="nearest neighbour (per UAV)")
    if np.all(np.isfinite(dmin)):
        ax.plot(t, dmin, "k", lw=1.4, label="min pairwise distance")
        i = int(np.argmin(dmin))
        ax.plot(t[i], dmin[i], "o", mfc="none", mec="k", ms=7)
        right = t[i] > t[0] + 0.7 * (t[-1] - t[0])
        ax.annotate(f"min {dmin[i]:.2f} m at {t[i]:.0f} s", (t[i], dmin[i]), xytext=(-8 if right else 8, 6),
                    textcoords="offset points", fontsize=8, ha="right" if right else "left", va="bottom",
                    bbox=dict(boxstyle="round,pad=0.15", fc="w", ec="none", alpha=0.8))
    a = float(sc.alpha_min)
    ax.axhline(a, color="#d62728", ls="--", lw=1.2, label=rf"$\alpha_{{min}}$ = {a:g} m")
    ax.axhspan(0, a, color="#d62728", alpha=0.08, lw=0)
    fin = nn[np.isfinite(nn)]
    top = max(4 * a, 1.1 * float(np.percentile(fin, 98))) if fin.size else 4 * a
    R = float(getattr(sc, "perception_radius", 0.0) or 0.0)
    if R > 0:                            # beyond the perception radius a distance is no concern
        top = min(top, max(1.5 * R, 6 * a))
    ax.set_ylim(0, top)
    ax.set_ylabel("distance [m]")
    ax.set_xlabel("time [s]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper right", ncol=2, framealpha=0.85)


def title_of(run, wrap: bool = False) -> str:
    """``name, seed — L UAVs, mission time, min distance (α_min), goal error, fallbacks, verdict``."""
    sc, m = run.scenario, (getattr(run, "metrics", None) or {})
    L = run.state.shape[1]
    parts = [f"{sc.name}, seed {getattr(run, 'seed', '?')}: {L} UAVs, {len(sc.corridors)} corridor"
             + ("s" if len(sc.corridors) != 1 else "")]
    if "mission_time" in m:
        parts.append(f"time {m['mission_time']:.1f} s")
    if "min_pairwise_distance" in m:
        parts.append(f"min distance {m['min_pairwise_distance']:.2f} m (α_min {sc.alpha_min:g} m)")
    if "goal_error" in m:
        parts.append(f"goal error {m['goal_error']:.2f} m")
    if "fallbacks" in m:
        parts.append(f"fallbacks {m['fallbacks']}")
    verdict = [w for w, key in (("safe", "safe"), ("complete", "complete")) if key in m]
    if verdict:
        parts.append(", ".join(w if m[w] else f"NOT {w}" for w in verdict))
    return (parts[0] + "\n" + " · ".join(parts[1:])) if wrap else " · ".join(parts)


# ----------------------------------------------------------------------------- the figure
def time_panels(run) -> list:
    """The time panels of the figure, top to bottom: "modes", "set_index" (only when some UAV
    was in a platoon, j(t) >= 0) and "distance"."""
    J = getattr(run, "set_index", None)
    has_j = J is not None and bool(np.any(np.asarray(J) >= 0))
    return ["modes"] + (["set_index"] if has_j else []) + ["distance"]


def figure_layout(run, ratios, *, height=8.2, width=12.0, side=6.0, box=None):
    """A figure with the map and time panels sharing their time axis (constrained layout).

    A tall arena puts the map left of the panels; a wide one puts it above them.

    Parameters
    ----------
    run : RunResult
    ratios : list of float
        Relative heights of the time panels, top to bottom.
    height : float
        Figure height of a tall layout, inches.
    width : float
        Figure width of a wide layout, inches.
    side : float
        Width of the time panels in a tall layout, inches.
    box : (lo, hi), optional
        The part of the plane the map shows (default: the arena, 1 m around it).

    Returns
    -------
    fig, map axes, list of time axes, tall (bool)
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    sc = run.scenario
    if box is None:
        box = (np.asarray(sc.constraints.arena_lower)[:2] - 1, np.asarray(sc.constraints.arena_upper)[:2] + 1)
    lo, hi = box
    aspect = (hi[1] - lo[1]) / (hi[0] - lo[0])          # map height / width
    tall = aspect >= 0.8
    if tall:                              # map left, time panels right
        map_w = 0.85 * height / aspect
        fig = Figure(figsize=(map_w + side + 1.6, height), layout="constrained")
        gs = fig.add_gridspec(len(ratios), 2, width_ratios=[map_w + 0.4, side], height_ratios=ratios)
        ax = fig.add_subplot(gs[:, 0])
        tax = [fig.add_subplot(gs[i, 1]) for i in range(len(ratios))]
    else:                                 # map on top, time panels below
        map_h = width * aspect * 0.78
        unit = 1.35 * width / 12.0
        fig = Figure(figsize=(width, map_h + unit * sum(ratios) + 0.6), layout="constrained")
        gs = fig.add_gridspec(1 + len(ratios), 1, height_ratios=[map_h] + [unit * r for r in ratios])
        ax = fig.add_subplot(gs[0])
        tax = [fig.add_subplot(gs[i + 1]) for i in range(len(ratios))]
    FigureCanvasAgg(fig)                  # no pyplot: no global state, no backend switch
    for a in tax[1:]:
        a.sharex(tax[0])
    for a in tax[:-1]:
        a.tick_params(labelbottom=False)
    return fig, ax, tax, tall


def figure_layout_3d(run, ratios, *, height=9.0, side=6.0):
    """Three orthographic views and the time panels: the top view x–y, the front view x–z below it
    (same x), the side view z–y beside it (same y), the time panels on the right; the fourth cell
    (below the side view) holds the legend.

    Parameters
    ----------
    run : RunResult
        Of a 3-D scenario.
    ratios : list of float
        Relative heights of the time panels, top to bottom.
    height : float
        Figure height, inches.
    side : float
        Width of the time panels, inches.

    Returns
    -------
    fig, views (dict "xy", "xz", "zy" -> axes), list of time axes, legend axes
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    sc = run.scenario
    ext = np.asarray(sc.constraints.arena_upper, float) - np.asarray(sc.constraints.arena_lower, float) + 2.0
    X, Y, Z = ext
    Z = max(Z, 0.12 * max(X, Y))                          # a flat arena still gets readable side views
    scale = 0.8 * height / (Y + Z)                         # inches per metre
    fig = Figure(figsize=((X + Z) * scale + side + 1.4, height), layout="constrained")
    gs = fig.add_gridspec(2, 3, width_ratios=[X, Z, side / scale], height_ratios=[Y, Z])
    views = {"xy": fig.add_subplot(gs[0, 0]), "zy": fig.add_subplot(gs[0, 1]), "xz": fig.add_subplot(gs[1, 0])}
    leg = fig.add_subplot(gs[1, 1])
    leg.axis("off")
    sub = gs[:, 2].subgridspec(len(ratios), 1, height_ratios=ratios)
    tax = [fig.add_subplot(sub[i]) for i in range(len(ratios))]
    FigureCanvasAgg(fig)
    for a in tax[1:]:
        a.sharex(tax[0])
    for a in tax[:-1]:
        a.tick_params(labelbottom=False)
    return fig, views, tax, leg


#: the orthographic views of a 3-D figure: (horizontal, vertical) position coordinates
VIEWS = {"xy": (0, 1), "xz": (0, 2), "zy": (2, 1)}


def plot_run(run, corridors, path, *, dpi=130):
    """Write the mission figure (PNG, PDF or SVG by the suffix of ``path``).

    Parameters
    ----------
    run : RunResult
        Uses ``scenario``, ``time`` (T,), ``state`` (T, L, n), ``mode`` (T, L), and when present
        ``set_index`` (T, L), ``level`` (T, L), ``corridor`` (T, L), ``events``, ``metrics``.
    corridors : list of CorridorData
    path : str or Path
    dpi : int

    Raises
    ------
    FileNotFoundError
        The folder of ``path`` does not exist (checked before drawing).
    """
    path = check_output(path)
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    L = run.state.shape[1]
    colors = uav_colors(L)
    names = mode_names(run)
    palette = mode_palette(names)
    panels = time_panels(run)
    heights = {"modes": 0.9 if L <= MAX_LABELLED else 1.6, "set_index": 1.2, "distance": 1.5}
    three = run.scenario.model.dim == 3
    if three:
        fig, views, tax, leg = figure_layout_3d(run, [heights[p] for p in panels])
        ax, tall = views["xy"], None
        for name, dims in VIEWS.items():
            h1 = draw_background(views[name], run, corridors, dims=dims, labels=name == "xy")
            h2 = draw_paths(views[name], run, colors, dims=dims, detail=name == "xy")
            views[name].set_title({"xy": "top view", "xz": "front view", "zy": "side view"}[name], fontsize=8,
                                  loc="left")
    else:
        fig, ax, tax, tall = figure_layout(run, [heights[p] for p in panels])
        h1 = draw_background(ax, run, corridors)
        h2 = draw_paths(ax, run, colors)
    tax = dict(zip(panels, tax))
    if three:
        leg.legend(handles=h1 + h2, loc="upper left", fontsize=6.5, frameon=False, borderaxespad=0.0)
    elif tall:
        fig.legend(handles=h1 + h2, loc="outside lower center", ncol=(len(h1 + h2) + 1) // 2, fontsize=7.5,
                   frameon=False, columnspacing=1.2)
    else:
        ax.legend(handles=h1 + h2, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, framealpha=0.9,
                  borderaxespad=0.0)
    if L > 10:
        sm = ScalarMappable(cmap=colormaps["viridis"], norm=Normalize(1, L))
        fig.colorbar(sm, ax=ax, shrink=0.5, pad=0.01, label="UAV (order of the team)")
    hm = draw_modes(tax["modes"], run, names, palette)
    tax["modes"].legend(handles=hm, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=len(hm), fontsize=7,
                  frameon=False, borderaxespad=0.1, handlelength=1.2, columnspacing=1.0)
    if "set_index" in tax:
        draw_set_index(tax["set_index"], run, colors, corridors)
    draw_distances(tax["distance"], run, colors)
    tax["distance"].set_xlim(run.time[0], run.time[-1])
    fig.suptitle(title_of(run), fontsize=10)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        fig.savefig(tmp, dpi=dpi)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path
