"""Families in the corridor's own frame: products of per-axis polygons (docs/method.md §1.1).

For a model of *per-axis form* — ``A = A₁ ⊗ I_d``, ``B = B₁ ⊗ I_d`` in the state order
``x = [p, v]`` (the double integrator of any dimension is one) — the dynamics commute with every
rotation ``Q`` of the position space applied to positions and velocities alike. In the frame of a
corridor (first axis along the corridor) the one-step recursion splits into ``d`` planar
recursions once the constraints are replaced by *products* of per-axis sets:

* inputs: the largest box ``V = ∏ [−h_k, h_k]`` with ``Q V ⊆ U`` (an inner set);
* velocities: likewise inside the velocity box; positions: the largest frame-aligned box inside
  ``region ∩ arena`` that holds the exit and the entrance (inner sets);
* disturbance: the per-axis projections of ``Qᵀ B_d D`` (their product is an outer set).

Every set built so is robust one-step controllable for the true constraints (it is for smaller
inputs, a smaller state set and a larger disturbance), so the certificates of
:mod:`setsynth.certify` — which know nothing of frames — still hold. A planar set's edge count is
bounded by dropping vertices (smallest cut-off area first) while the previous set stays inside:
the family stays nested. The proof is in docs/method.md §1.1.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import EmptySetError, FacetBoundError, RegionBoxError
from ..geometry import contains_polytope, depth, vertices, volume
from ..sets import Polytope, Zonotope
from ..tolerance import Tolerance, get_tolerance
from .family import Family, one_step_set
from .gains import lqr_gain
from .invariant import max_rpi, min_rpi

#: ``corridors[].max_facets`` when not given (or the facets of T_0, when it has more)
DEFAULT_MAX_FACETS = 64


@dataclass(frozen=True)
class AxisForm:
    """``A = A1 ⊗ I_d``, ``B = B1 ⊗ I_d`` (state ``[p, v]``, ``p ∈ R^d``)."""

    A1: np.ndarray   # (2, 2)
    B1: np.ndarray   # (2, 1)
    d: int


def axis_form(A, B) -> AxisForm | None:
    """The per-axis form of ``(A, B)``, or None when the model has none.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)

    Returns
    -------
    AxisForm or None
        None unless ``n = 2 d``, ``m = d`` and both matrices are Kronecker products with ``I_d``
        (to 1e-12 relative).
    """
    A, B = np.asarray(A, float), np.asarray(B, float)
    n, m = B.shape
    if n % 2 or m != n // 2 or A.shape != (n, n):
        return None
    d = m
    A1 = A[np.ix_([0, d], [0, d])]
    B1 = B[np.ix_([0, d], [0])]
    scale = max(1.0, float(np.abs(A).max()), float(np.abs(B).max()))
    if (np.abs(A - np.kron(A1, np.eye(d))).max() > 1e-12 * scale
            or np.abs(B - np.kron(B1, np.eye(d))).max() > 1e-12 * scale):
        return None
    return AxisForm(A1, B1, d)


def corridor_frame(entrance_p, exit_p) -> np.ndarray:
    """Orthogonal ``Q`` (d × d) whose first column points from the exit to the entrance.

    In 3-D the third column is the vertical's component across the axis (the world ``x`` axis's
    for a vertical corridor); in 2-D the second column is the first turned by +90°. When the two
    positions coincide (an entrance that differs from the exit by its velocity only), the world axes.

    Parameters
    ----------
    entrance_p, exit_p : ndarray, shape (d,)

    Returns
    -------
    ndarray, shape (d, d)
    """
    a = np.asarray(entrance_p, float) - np.asarray(exit_p, float)
    d = len(a)
    nrm = np.linalg.norm(a)
    if nrm <= 1e-12 * max(1.0, float(np.abs(exit_p).max())):
        return np.eye(d)                     # entrance and exit at one position: the world axes
    a = a / nrm
    if d == 1:
        return a[:, None]
    if d == 2:
        return np.column_stack([a, [-a[1], a[0]]])
    if d == 3:
        up = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        w = up - (up @ a) * a
        w /= np.linalg.norm(w)
        return np.column_stack([a, np.cross(w, a), w])
    Qm, _ = np.linalg.qr(np.column_stack([a, np.eye(d)]))
    return Qm[:, :d] * np.sign(Qm[:, 0] @ a)


def _solve_log_volume(n_var: int, rows: np.ndarray, rhs: np.ndarray, width, what: str) -> np.ndarray:
    """argmax Σ log(width(z)) s.t. rows z <= rhs (cvxpy, Clarabel, SCS as fallback).

    ``width`` maps z to the widths. The result is only a candidate: callers check it.
    """
    import warnings

    import cvxpy as cp
    z = cp.Variable(n_var)
    prob = cp.Problem(cp.Maximize(cp.sum(cp.log(width(z)))), [rows @ z <= rhs])
    with warnings.catch_warnings():                   # an inaccurate solve is judged by the caller's check
        warnings.simplefilter("ignore")
        try:
            prob.solve(solver=cp.CLARABEL)
        except cp.error.SolverError:
            try:
                prob.solve(solver=cp.SCS)
            except cp.error.SolverError:
                pass
    if prob.status not in ("optimal", "optimal_inaccurate") or z.value is None:
        raise RegionBoxError(f"{what}: no frame-aligned box fits ({prob.status})")
    return np.asarray(z.value, float)


def inner_box(Q: np.ndarray, half: np.ndarray, at_least=None) -> np.ndarray:
    """Half-widths ``h`` of the largest-volume box with ``Q · box(h) ⊆ box(half)``.

    ``|Q| h <= half`` (entrywise absolute values) is the exact condition; the result is shrunk by
    1e-12 relative so that it holds in floating point.

    Parameters
    ----------
    Q : ndarray, shape (d, d), orthogonal
    half : ndarray, shape (d,)
    at_least : ndarray, shape (d,), optional
        Wanted lower bounds on ``h`` (e.g. the entrance velocity in the frame); kept when some
        box meets them, ignored otherwise.

    Returns
    -------
    ndarray, shape (d,)
    """
    M = np.abs(Q)
    d = len(half)
    if np.allclose(M @ M.T, np.eye(d), atol=1e-12):               # a signed permutation: exact
        return np.abs(Q.T) @ half
    h = None
    if at_least is not None and np.any(np.asarray(at_least) > 0):
        lb = np.asarray(at_least, float) * (1 + 1e-9)
        try:
            h = _solve_log_volume(d, np.vstack([M, -np.eye(d)]), np.r_[half, -lb], lambda z: z, "inner box")
            if np.any(h < lb * (1 - 1e-6)) or np.any(M @ h > half * (1 + 1e-6)):
                h = None
        except RegionBoxError:
            h = None
    if h is None:
        h = _solve_log_volume(d, M, half, lambda z: z, "inner box")
    h = h * min(1.0, float(np.min(half / np.maximum(M @ h, 1e-300))))
    return h * (1 - 1e-12)


def region_box(Q, p0, P: Polytope, points) -> tuple[np.ndarray, np.ndarray]:
    """The largest-volume box ``{p0 + Q s : lo <= s <= hi}`` inside ``P`` holding ``points`` and room.

    The room is the cube of half-width 0.9 ρ about ``p0`` (the exit), ρ the half-width of the
    largest frame-aligned cube about it inside ``P``: a box that only touches the exit would leave
    no room for the terminal set. The result is checked: it lies in ``P`` and holds the points
    (within 1e-9 m), else :class:`~setsynth.errors.RegionBoxError`.

    Parameters
    ----------
    Q : ndarray, shape (d, d)
    p0 : ndarray, shape (d,)
        Origin of the frame coordinates ``s``.
    P : Polytope
        Dimension d (region ∩ arena).
    points : ndarray, shape (k, d)
        Must lie in the box (exit, entrance).

    Returns
    -------
    lo, hi : ndarray, shape (d,)
    """
    d = len(p0)
    Ar = P.A @ Q
    br = P.b - P.A @ p0
    pos, neg = np.maximum(Ar, 0.0), np.maximum(-Ar, 0.0)
    S = (np.asarray(points, float) - p0) @ Q                        # frame coordinates of the points
    Vf = (vertices(P) - p0) @ Q                                     # a box in this frame: take it whole
    lo_b, hi_b = Vf.min(axis=0), Vf.max(axis=0)
    if np.all(pos @ hi_b - neg @ lo_b - br <= 1e-12 * max(1.0, float(np.abs(br).max()))):
        return lo_b, hi_b
    rows = [np.hstack([-neg, pos])]                                 # z = [lo, hi]
    rhs = [br]
    # the exit's room: ρ = min over rows of b'/‖a'‖₁ (the cube [−ρ, ρ]^d inside every row)
    rho = float(np.min(br / np.maximum(np.abs(Ar).sum(axis=1), 1e-300)))
    if rho <= 0:
        raise RegionBoxError("region box: the exit lies on the region's boundary")
    S = np.vstack([S, np.full(d, 0.9 * rho), np.full(d, -0.9 * rho)])
    for s in S:                                                     # lo <= s <= hi
        rows += [np.hstack([np.eye(d), np.zeros((d, d))]), np.hstack([np.zeros((d, d)), -np.eye(d)])]
        rhs += [s, -s]
    z = _solve_log_volume(2 * d, np.vstack(rows), np.concatenate(rhs), lambda z: z[d:] - z[:d], "region box")
    lo, hi = z[:d], z[d:]
    lo_pts, hi_pts = S.min(axis=0), S.max(axis=0)
    lo, hi = np.minimum(lo, lo_pts), np.maximum(hi, hi_pts)      # a solver result must hold the points
    for eps in (0.0, 1e-12, 1e-9, 1e-6, 1e-3):                    # back inside in floating point
        lo_e, hi_e = lo_pts + (lo - lo_pts) * (1 - eps), hi_pts + (hi - hi_pts) * (1 - eps)
        if np.all(pos @ hi_e - neg @ lo_e - br <= 0):
            return lo_e, hi_e
    raise RegionBoxError("region box: the exit (with room for the terminal set) and the entrance do not fit "
                         "in one box of the corridor's frame inside the region")


# ------------------------------------------------------------------ planar facet bound
def _ccw(V: np.ndarray) -> np.ndarray:
    c = V.mean(axis=0)
    return V[np.argsort(np.arctan2(V[:, 1] - c[1], V[:, 0] - c[0]))]


def _polygon_rows(V: np.ndarray) -> Polytope:
    E = np.roll(V, -1, axis=0) - V
    N = np.column_stack([E[:, 1], -E[:, 0]])
    s = np.linalg.norm(N, axis=1)
    N = N / s[:, None]
    return Polytope(N, np.sum(N * V, axis=1))


def reduce_polygon(S: Polytope, inner: Polytope, budget: int, tol: Tolerance | None = None) -> tuple[Polytope, int]:
    """An inner approximation of a convex polygon with at most ``budget`` edges that holds ``inner``.

    Vertices of ``S`` are dropped one at a time, smallest cut-off triangle first; a vertex may go
    only if every vertex of ``inner`` stays on the inner side of the new edge. Dropping vertex
    ``v_i`` replaces ``S`` by ``S ∩ {x : n·x <= n·v_{i−1}}`` (n the new edge's normal), so the
    result is ``⊆ S`` and ``⊇ inner`` (docs/method.md §1.1).

    Parameters
    ----------
    S, inner : Polytope
        Dimension 2, ``inner ⊆ S``.
    budget : int
        Largest number of edges (>= 3).

    Returns
    -------
    Polytope, int
        The polygon (unit-normal rows) and the number of vertices dropped. The polygon has more
        than ``budget`` edges only if no vertex could be dropped (the caller decides).
    """
    tol = get_tolerance(tol)
    V = _ccw(vertices(S, tol))
    if len(V) <= budget:
        return S, 0
    W = vertices(inner, tol)
    dropped = 0
    while len(V) > budget:
        a, c = np.roll(V, 1, axis=0), np.roll(V, -1, axis=0)
        N = np.column_stack([c[:, 1] - a[:, 1], a[:, 0] - c[:, 0]])          # outward for CCW
        N /= np.maximum(np.linalg.norm(N, axis=1), 1e-300)[:, None]
        ok = np.max(W @ N.T - np.sum(N * a, axis=1), axis=0) <= tol.atol
        area = 0.5 * np.abs((V[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (V[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
        if not ok.any():
            break
        i = int(np.argmin(np.where(ok, area, np.inf)))
        V = np.delete(V, i, axis=0)
        dropped += 1
    return _polygon_rows(V), dropped


# ------------------------------------------------------------------ the product family
@dataclass
class FrameData:
    """The frame construction of one corridor (stored with the family, docs/contract-extensions.md).

    Attributes
    ----------
    Q : ndarray, shape (d, d)
        Frame axes as columns (axis 0 along the corridor).
    u_half, v_half : ndarray, shape (d,)
        Per-axis input and velocity half-widths of the inner boxes.
    lo, hi : ndarray, shape (d,)
        Position box in frame coordinates (relative to the exit).
    w_gen : list of ndarray, shape (2, q)
        Per-axis disturbance generators (the projections of Qᵀ B_d D).
    dropped : list of int
        Vertices dropped by the facet bound, per set.
    exact_constraints : bool
        The product constraints equal the true ones (a signed-permutation frame, a box region, a
        disturbance that acts per axis): then every set without dropped vertices *is* the exact
        one-step set of the previous one (docs/method.md §1.1, Lemma 1).
    """

    Q: np.ndarray
    u_half: np.ndarray
    v_half: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    w_gen: list
    dropped: list
    exact_constraints: bool = False
    seconds: dict = field(default_factory=dict)       # "terminal", "families": wall time of each stage

    def exact_step(self, j: int) -> bool:
        """True when ``T_j`` is, by construction, the exact one-step set of ``T_{j−1}``."""
        return self.exact_constraints and j >= 1 and self.dropped[j] == 0


def world_product(polys, Q: np.ndarray, e: np.ndarray) -> Polytope:
    """``{x : (q_k·(p − p_e), q_k·(v − v_e)) ∈ P_k for every axis k}`` as one H-polytope.

    Parameters
    ----------
    polys : list of Polytope
        One per axis, dimension 2, in (frame position, frame velocity) coordinates.
    Q : ndarray, shape (d, d)
    e : ndarray, shape (2 d,)
        The exit state (origin of the frame coordinates).

    Returns
    -------
    Polytope
        Dimension ``2 d``; rows are the axes' rows in order.
    """
    rows, rhs = [], []
    for k, P in enumerate(polys):
        q = Q[:, k]
        Aw = np.hstack([np.outer(P.A[:, 0], q), np.outer(P.A[:, 1], q)])
        rows.append(Aw)
        rhs.append(P.b + Aw @ e)
    return Polytope(np.vstack(rows), np.concatenate(rhs))


def frame_terminal_gain(form: AxisForm, Qw: np.ndarray, Rw: np.ndarray) -> np.ndarray:
    """The per-axis LQR gain ``F1`` (1 × 2) for the axis-averaged weights.

    ``Qw`` (n × n) and ``Rw`` (m × m) are the scenario's weights; the frame uses one gain on
    every axis, from the mean position weight, the mean velocity weight and the mean input weight
    (exact when the weights are the same on every axis, as in every shipped scenario), so that the
    world gain ``F = F1 ⊗ I_d`` is the same in every frame.
    """
    d = form.d
    q = np.diag(Qw)
    r = float(np.mean(np.diag(Rw)))
    return lqr_gain(form.A1, form.B1, np.diag([q[:d].mean(), q[d:].mean()]), np.array([[r]]))


def frame_family(form: AxisForm, Bd, d_box, u_box, v_box, pos_set: Polytope, entrance, exit_, *,
                 Qw, Rw, terminal_kind: str = "max_rpi", epsilon: float = 0.05, max_sets: int = 60,
                 max_facets: int | None = None, tol: Tolerance | None = None, progress=None):
    """The terminal set and controllable family of a corridor, built per axis in its frame.

    Parameters
    ----------
    form : AxisForm
    Bd : ndarray, shape (n, q)
    d_box, u_box, v_box : ndarray
        Half-widths of D (q), U (d) and the velocity box (d).
    pos_set : Polytope
        Dimension d: the corridor region intersected with the arena.
    entrance, exit_ : ndarray, shape (n,)
    Qw, Rw : ndarray
        Terminal LQR weights, (n, n) and (d, d).
    terminal_kind : {"max_rpi", "min_rpi"}
    max_facets : int, optional
        Bound on the facets of every ``T_j`` (all axes together); default 64, or the facets of
        ``T_0`` when it has more.

    Returns
    -------
    F : ndarray, shape (d, n)
        World terminal gain ``F1 ⊗ I_d``.
    family : Family
        World sets; ``paths`` name the construction per set.
    info : dict
        Terminal-set data (``kind``, ``k_star`` per axis or the min-RPI data).
    frame : FrameData

    Raises
    ------
    EmptySetError
        An empty terminal set or one-step set, or no box fits in the region.
    FacetBoundError
        ``T_0`` alone has more than ``max_facets`` facets (every later set then meets the bound).
    """
    tol = get_tolerance(tol)
    t_start = time.perf_counter()
    d = form.d
    e = np.asarray(exit_, float)
    x_in = np.asarray(entrance, float)
    Q = corridor_frame(x_in[:d], e[:d])
    uh = inner_box(Q, np.asarray(u_box, float))
    vh = inner_box(Q, np.asarray(v_box, float), at_least=np.abs(Q.T @ (x_in[d:] - e[d:])))
    lo, hi = region_box(Q, e[:d], pos_set, np.vstack([e[:d], x_in[:d]]))
    Qb = np.kron(np.eye(2), Q)
    M = Qb.T @ np.asarray(Bd, float) * np.asarray(d_box, float)[None, :]   # frame disturbance generators
    Wk = [Zonotope(np.zeros(2), M[[k, d + k], :]) for k in range(d)]
    Uk = [Zonotope.box([uh[k]]) for k in range(d)]
    Xk = [Polytope.box([lo[k], -vh[k]], [hi[k], vh[k]]) for k in range(d)]
    F1 = frame_terminal_gain(form, Qw, Rw)
    AK1 = form.A1 + form.B1 @ F1
    T0k: list = []
    info: dict = {"kind": terminal_kind, "synthesis": "frame"}
    for k in range(d):
        Z = Polytope(np.vstack([Xk[k].A, F1, -F1]), np.r_[Xk[k].b, uh[k], uh[k]])
        if terminal_kind == "max_rpi":
            O, ks = max_rpi(AK1, Z, Wk[k], tol=tol)
            info[f"k_star_axis{k}"] = ks
            info["k_star"] = max(info.get("k_star", 0), ks)         # the product's determination index
        else:
            O, mi = min_rpi(AK1, Wk[k], epsilon=epsilon, tol=tol)
            info.update({f"{key}_axis{k}": v for key, v in mi.items()})
            if not contains_polytope(Z, O, tol):
                raise EmptySetError("the minimal RPI approximation violates the constraints")
        T0k.append(O)
    frame = FrameData(Q, uh, vh, lo, hi, [W.generators for W in Wk], [0],
                      _exact_constraints(Q, M, pos_set, e[:d], lo, hi, tol))
    frame.seconds["terminal"] = time.perf_counter() - t_start
    if max_facets is None:
        max_facets = max(DEFAULT_MAX_FACETS, sum(O.n_facets for O in T0k))
    if sum(O.n_facets for O in T0k) > max_facets:
        raise FacetBoundError(f"T_0 has {sum(O.n_facets for O in T0k)} facets > max_facets = {max_facets} (the "
                              f"terminal set is not approximated); raise corridors[].max_facets")
    sets = [world_product(T0k, Q, e)]
    volumes = [product_volume(T0k)]
    paths = ["frame"]
    cur = T0k
    reason = "covered" if sets[0].contains(x_in, tol) and depth(sets[0], x_in) > tol.atol else "max_sets"
    while reason == "max_sets" and len(sets) <= max_sets:
        new = [one_step_set(cur[k], form.A1, form.B1, Uk[k], Wk[k], Xk[k], tol) for k in range(d)]
        new, dropped = _bound_facets(new, cur, max_facets, tol)
        saturated = all(contains_polytope(cur[k], new[k], tol.with_(atol=tol.merge)) for k in range(d))
        Tj = world_product(new, Q, e)
        sets.append(Tj)
        volumes.append(product_volume(new))
        paths.append("frame" + (f",dropped={dropped}" if dropped else ""))
        frame.dropped.append(dropped)
        cur = new
        if progress is not None:
            progress(len(sets) - 1, Tj)
        if Tj.contains(x_in, tol) and depth(Tj, x_in) > tol.atol:
            reason = "covered"
        elif saturated:
            reason = "saturated"
    fam = Family(sets, reason, paths, depth(sets[-1], x_in), volumes)
    frame.seconds["families"] = time.perf_counter() - t_start - frame.seconds["terminal"]
    return np.kron(F1, np.eye(d)), fam, info, frame


def _exact_constraints(Q, M, pos_set: Polytope, p0, lo, hi, tol) -> bool:
    """Do the frame's product sets equal U, X_c and B_d D (not only bound them)?"""
    d = len(p0)
    A = np.abs(Q)
    if not np.allclose(A @ A.T, np.eye(d), atol=1e-12):                     # not a signed permutation
        return False
    rows = np.abs(M) > 1e-15 * max(1.0, float(np.abs(M).max()))
    for k in range(d):                                                      # each generator on one axis
        others = np.delete(np.arange(2 * d), [k, d + k])
        if np.any(rows[[k, d + k]].any(axis=0) & rows[others].any(axis=0)):
            return False
    corners = np.array(np.meshgrid(*[[lo[k], hi[k]] for k in range(d)])).reshape(d, -1).T
    V = vertices(pos_set, tol)                                              # region ⊆ box as well
    S = (V - p0) @ Q
    box_ok = np.all(S >= lo - 1e-9) and np.all(S <= hi + 1e-9)
    return bool(box_ok and np.all(pos_set.residual(p0 + corners @ Q.T) <= 1e-9))


def _bound_facets(polys, prev, max_facets: int, tol):
    """Keep the axes' edges at most ``max_facets`` in total (``prev`` is within it).

    First vertices are dropped (largest axis first, :func:`reduce_polygon`); if that is not
    enough, axes keep their previous polygon ``T_{j−1}^k`` — always admissible (docs/method.md §1.1:
    ``T_{j−1}^k ⊆ Pre_k(T_{j−2}^k) ⊆ Pre_k(T_{j−1}^k)``) — the axis that grows least first.
    """
    polys = list(polys)
    total = sum(P.n_facets for P in polys)
    dropped = 0
    if total <= max_facets:
        return polys, 0
    order = np.argsort([-P.n_facets for P in polys])
    for k in order:
        excess = total - max_facets
        if excess <= 0:
            break
        budget = max(3, polys[k].n_facets - excess)
        R, n = reduce_polygon(polys[k], prev[k], budget, tol)
        total += R.n_facets - polys[k].n_facets
        polys[k] = R
        dropped += n
    if total > max_facets:
        gain = [volume(P) / max(volume(Q), 1e-300) for P, Q in zip(polys, prev)]
        for k in np.argsort(gain):
            if total <= max_facets:
                break
            total += prev[k].n_facets - polys[k].n_facets
            polys[k] = prev[k]
            dropped += 1
    return polys, dropped


def product_volume(polys) -> float:
    """Volume of a product of planar polygons (the frame map is orthogonal: volumes are kept)."""
    return float(np.prod([volume(P) for P in polys]))
