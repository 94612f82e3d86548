"""The mission figure (matplotlib, an optional extra): the analogue of the paper's Fig. 3."""
from __future__ import annotations

import numpy as np


def _polygon_of(A, b):
    """Vertices (CCW) of a 2-D polygon {p : A p <= b} by pairwise line intersections."""
    pts = []
    for i in range(len(b)):
        for k in range(i + 1, len(b)):
            M = np.array([A[i], A[k]])
            if abs(np.linalg.det(M)) < 1e-12:
                continue
            p = np.linalg.solve(M, [b[i], b[k]])
            if np.all(A @ p <= b + 1e-7):
                pts.append(p)
    P = np.unique(np.round(np.array(pts), 9), axis=0)
    c = P.mean(axis=0)
    return P[np.argsort(np.arctan2(P[:, 1] - c[1], P[:, 0] - c[0]))]


def _projection(H, h, dims=(0, 1)):
    """Position projection of a 4-D polytope, through its vertices (scipy Qhull)."""
    from scipy.optimize import linprog
    from scipy.spatial import ConvexHull, HalfspaceIntersection
    n = H.shape[1]
    res = linprog(np.r_[np.zeros(n), -1.0], A_ub=np.hstack([H, np.linalg.norm(H, axis=1)[:, None]]), b_ub=h,
                  bounds=[(None, None)] * n + [(0, None)], method="highs")
    V = HalfspaceIntersection(np.hstack([H, -h[:, None]]), res.x[:n]).intersections[:, list(dims)]
    return V[ConvexHull(V).vertices]


def plot_run(run, corridors, path):
    """Write the figure: trajectories over the arena, and j(t) / pairwise distance over time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon
    sc = run.scenario
    fig = plt.figure(figsize=(13, 7.5))
    ax = fig.add_axes([0.05, 0.07, 0.5, 0.88])
    lo, hi = sc.constraints.arena_lower, sc.constraints.arena_upper
    ax.add_patch(Polygon([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]], fill=False, lw=1.5))
    for ob in sc.obstacles:
        ax.add_patch(Polygon(np.asarray(ob), color="0.55", alpha=0.8, lw=0))
    for c in corridors:
        for j in range(len(c.sets) - 1, -1, -2):
            V = _projection(*c.sets[j])
            ax.add_patch(Polygon(V, fill=False, lw=0.5, color="tab:green", alpha=0.6))
        ax.plot(*c.entrance[:2], "g^", ms=7)
        ax.plot(*c.exit[:2], "gv", ms=7)
        ax.annotate(c.name, c.exit[:2], xytext=(6, 4), textcoords="offset points", color="tab:green")
    ax.plot(*sc.team.goal[:2], "r*", ms=14, label="goal $x_f$")
    colors = plt.cm.tab10(np.arange(run.state.shape[1]) % 10)
    ids = sorted(sc.team.start)
    for k, uid in enumerate(ids):
        P = run.state[:, k, :2]
        ax.plot(P[:, 0], P[:, 1], color=colors[k], lw=1.2, label=f"UAV {uid}")
        ax.plot(*P[0], "o", color=colors[k], ms=4)
    marks = {"aggregate": ("s", "grid → platoon"), "disaggregate": ("D", "platoon → grid")}
    for kind, (mk, label) in marks.items():
        pts = [run.state[int(round(e[0] / sc.model.Ts)), ids.index(e[1]), :2] for e in run.events if e[2] == kind]
        if pts:
            pts = np.array(pts)
            ax.plot(pts[:, 0], pts[:, 1], mk, mfc="none", mec="k", ms=7, label=label)
    ax.set_xlim(lo[0] - 1, hi[0] + 1)
    ax.set_ylim(lo[1] - 1, hi[1] + 1)
    ax.set_aspect("equal")
    ax.set_xlabel("$p_x$ [m]")
    ax.set_ylabel("$p_y$ [m]")
    ax.legend(loc="upper left", fontsize=7)
    ax.set_title(f"{sc.name}, seed {run.seed}")
    a1 = fig.add_axes([0.62, 0.56, 0.35, 0.38])
    for k, uid in enumerate(ids):
        j = run.set_index[:, k].astype(float)
        j[j < 0] = np.nan
        a1.plot(run.time, j, color=colors[k], lw=1)
    a1.set_ylabel("set index j(t)")
    a1.grid(alpha=0.3)
    a2 = fig.add_axes([0.62, 0.08, 0.35, 0.38])
    P = run.state[:, :, :2]
    I, J = np.triu_indices(P.shape[1], 1)
    dmin = np.min(np.linalg.norm(P[:, I] - P[:, J], axis=2), axis=1) if len(I) else np.zeros(len(P))
    a2.plot(run.time, dmin, "k", lw=1, label="min pairwise distance")
    a2.axhline(sc.alpha_min, color="r", ls="--", label=r"$\alpha_{min}$")
    a2.set_yscale("log")
    a2.set_xlabel("time [s]")
    a2.set_ylabel("distance [m]")
    a2.legend(fontsize=8)
    a2.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)
