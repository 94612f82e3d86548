"""Robust one-step controllable families (METHOD §1.4, the paper's (25)-(26)).

``T_j = {x ∈ X_c : ∃u ∈ U, A x + B u ∈ T_{j−1} ⊖ B_d D}``. For invertible A,
``T_j = A⁻¹((T_{j−1} ⊖ B_d D) ⊕ (−B U)) ∩ X_c`` (exact, H-form throughout except
one vertex pass for the Minkowski sum); otherwise the lifted set in (x, u) is
projected onto x through its vertices.

With a facet budget (``max_facets``) the family is the *bounded* recursion of
docs/method.md §1 ("Bounded set complexity"): the exact set is taken while it and
its sum with the growth segment fit in the budget; from then on
``T_j = T_m ⊕ [0, δ_j] d`` (the last exact set swept along the corridor
direction ``d``), with the largest ``δ_j`` for which ``T_j`` still lies in the
exact one-step set of ``T_{j−1}``. Every such ``T_j`` lies between ``T_{j−1}``
and the exact set, so it is robust one-step controllable to ``T_{j−1}``, and
its facet normals do not change with ``δ_j`` (the normal fan of a Minkowski sum
does not depend on positive scalings of the summands).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linprog
from scipy.sparse import csr_matrix, identity, kron
from scipy.sparse import hstack as sp_hstack
from scipy.sparse import vstack as sp_vstack
from scipy.spatial import ConvexHull, QhullError

from ..errors import EmptySetError, GeometryError
from ..geometry import contains_polytope, depth, intersection, minimal, pontryagin_diff, preimage
from ..geometry.conversion import hull
from ..sets import Polytope, Zonotope
from ..tolerance import Tolerance, get_tolerance

STOP_REASONS = ("covered", "saturated", "max_sets")


class FacetBudgetError(GeometryError):
    """``max_facets`` is below what the terminal set (and its sweep) needs."""

# exact volumes (for @volume_ratio) only where Qhull computes them quickly
VOLUME_MAX_DIM = 4
VOLUME_MAX_VERTICES = 20000


@dataclass
class Family:
    """A nested family ``T_0 ⊆ T_1 ⊆ … ⊆ T_N`` with its stop reason and conversion paths.

    ``volume_ratio[j]`` is ``vol(T_j) / vol(exact one-step set of T_{j−1})`` (1 where the
    exact set was kept, NaN where its volume was not computed, and for ``T_0``);
    ``modes[j]`` is ``"given"``, ``"exact"`` or ``"swept"`` (the bounded recursion).
    """

    sets: list[Polytope]
    stop_reason: str
    paths: list[str] = field(default_factory=list)   # conversion path per set
    entrance_depth: float = float("nan")             # min_i (b_i − a_i·x_in) in T_N
    volume_ratio: list[float] = field(default_factory=list)
    modes: list[str] = field(default_factory=list)
    max_facets: int | None = None

    def __len__(self) -> int:
        return len(self.sets)

    def index_of(self, x) -> int:
        """``min {j : x ∈ T_j}``, or −1 outside every set."""
        for j, T in enumerate(self.sets):
            if T.contains(x):
                return j
        return -1


def _exact_step(T: Polytope, A, B, U, W: Zonotope, Xc: Polytope, tol: Tolerance, log):
    """The exact one-step set of T and its vertices (invertible A). Shapes: (k, n) vertices."""
    Tt = pontryagin_diff(T, W)
    n = B.shape[0]
    if not isinstance(U, Zonotope):
        raise TypeError("one_step_set with invertible A expects U as a Zonotope (box)")
    Ttm, VT = minimal(Tt, tol, log, verify=False, return_vertices=True)
    VU = U.linear_image(-np.asarray(B, float)).vertices()
    S, rec = hull((VT[:, None, :] + VU[None, :, :]).reshape(-1, n), tol)
    if log is not None:
        log.append(rec)
    return minimal(intersection(preimage(S, A), Xc), tol, log, verify=False, return_vertices=True)


def one_step_set(T: Polytope, A, B, U: Polytope | Zonotope, W: Zonotope, Xc: Polytope,
                 tol: Tolerance | None = None, log=None, *, return_vertices: bool = False):
    """``{x ∈ X_c : ∃u ∈ U, A x + B u ∈ T ⊖ W}`` as a minimal H-polytope.

    Returns
    -------
    Polytope, or (Polytope, ndarray shape (k, n)) with ``return_vertices`` (its vertices).
    """
    tol = get_tolerance(tol)
    A, B = np.asarray(A, float), np.asarray(B, float)
    n, m = B.shape
    if np.linalg.cond(A) < 1e10:
        P, V = _exact_step(T, A, B, U, W, Xc, tol, log)
        return (P, V) if return_vertices else P
    # lifted form: {(x, u) : A x + B u ∈ Tt, u ∈ U, x ∈ Xc}, projected onto x
    Tt = pontryagin_diff(T, W)
    Up = U if isinstance(U, Polytope) else Polytope(*_box_rows(U))
    L = Polytope(np.vstack([np.hstack([Tt.A @ A, Tt.A @ B]),
                            np.hstack([np.zeros((Up.n_facets, n)), Up.A]),
                            np.hstack([Xc.A, np.zeros((Xc.n_facets, m))])]),
                 np.concatenate([Tt.b, Up.b, Xc.b]))
    from ..geometry import vertices
    V = vertices(L, tol, log)[:, :n]
    P, rec = hull(V, tol)
    if log is not None:
        log.append(rec)
    if return_vertices:
        from ..geometry import vertices as _v
        return P, _v(P, tol)
    return P


def _box_rows(Z: Zonotope):
    G = Z.generators
    if G.shape[0] != G.shape[1] or np.count_nonzero(G - np.diag(np.diag(G))):
        raise TypeError("input set must be a box")
    h = np.abs(np.diag(G))
    e = np.eye(len(h))
    return np.vstack([e, -e]), np.concatenate([h + Z.center, h - Z.center])


# ------------------------------------------------------------------ bounded recursion
def sweep_normals(V: np.ndarray, d: np.ndarray, tol: Tolerance) -> np.ndarray:
    """Facet normals of ``conv(V) ⊕ [0, δ] d`` for any δ > 0 (shape (f, n), unit rows)."""
    P, _ = hull(np.vstack([V, V + d]), tol)
    return P.A


def sweep_polytope(N: np.ndarray, V: np.ndarray, d: np.ndarray, delta: float) -> Polytope:
    """``conv(V) ⊕ [0, δ] d`` in H-form with the fixed normals ``N`` (rows of shape (n,)).

    ``h(a) = max_v a·v + δ max(0, a·d)`` along every normal; exact for δ >= 0.
    """
    return Polytope(N, np.max(V @ N.T, axis=0) + delta * np.maximum(N @ d, 0.0))


def max_sweep(V: np.ndarray, d: np.ndarray, target: Polytope, delta0: float, A, B, u_box, W: Zonotope,
              Xc: Polytope, tol: Tolerance) -> float:
    """Largest ``δ >= δ0`` with ``conv(V) + δ d`` inside ``Pre(target ⊖ W) ∩ X_c`` (one LP).

    Variables ``(δ, u_1 … u_k)``, one input per vertex ``v_i`` of the base:
    ``H̃ A (v_i + δ d) + H̃ B u_i <= h̃``, ``|u_i| <= u_box``; ``X_c`` bounds δ in closed form.
    Returns ``δ0`` when no larger δ is feasible (or the LP fails).
    """
    Tt = pontryagin_diff(target, W)
    H, h = Tt.A, Tt.b
    k, n = V.shape
    m = B.shape[1]
    # X_c: rows with Xc.A d > 0 bound δ
    gx = Xc.A @ d
    lim = np.inf
    pos = gx > tol.ztol
    if pos.any():
        lim = float(np.min((Xc.b[pos] - np.max(V @ Xc.A[pos].T, axis=0)) / gx[pos]))
    if not lim > delta0:
        return delta0
    HA, HB = H @ A, H @ B
    col = csr_matrix((HA @ d)[:, None])
    blocks = kron(identity(k, format="csr"), csr_matrix(HB), format="csr")
    Aub = sp_hstack([sp_vstack([col] * k), blocks], format="csr")
    bub = (h[None, :] - V @ HA.T).ravel()
    c = np.zeros(1 + k * m)
    c[0] = -1.0
    bounds = [(delta0, None if not np.isfinite(lim) else lim)] + [(-ub, ub) for ub in u_box] * k
    res = linprog(c, A_ub=Aub, b_ub=bub, bounds=bounds, method="highs")
    if res.status != 0:
        return delta0
    return max(delta0, float(res.x[0]))


def _reach_residual(V: np.ndarray, target: Polytope, A, B, u_box, W: Zonotope) -> float:
    """``max_i min_{|u|<=u_box} max_r [H̃(A v_i + B u) − h̃]_r`` over the rows ``v_i`` of V (<= 0: all reach)."""
    Tt = pontryagin_diff(target, W)
    H, h = Tt.A, Tt.b
    k, m = len(V), B.shape[1]
    r = len(h)
    block = sp_hstack([csr_matrix(H @ B), csr_matrix(-np.ones((r, 1)))], format="csr")
    res = linprog(np.tile(np.r_[np.zeros(m), 1.0], k), A_ub=kron(identity(k, format="csr"), block, format="csr"),
                  b_ub=(h[None, :] - V @ (H @ A).T).ravel(),
                  bounds=([(-ub, ub) for ub in u_box] + [(None, None)]) * k, method="highs")
    if res.status != 0:
        return float("inf")
    return float(np.max(res.x.reshape(k, m + 1)[:, -1]))


def max_clipped_sweep(V: np.ndarray, N: np.ndarray, d: np.ndarray, target: Polytope, delta0: float, A, B, u_box,
                      W: Zonotope, Xc: Polytope, tol: Tolerance, iters: int = 12) -> float:
    """Largest ``δ >= δ0`` (bisection) with ``(conv(V) ⊕ [0, δ] d) ∩ X_c`` robustly reaching ``target``.

    Used once the unclipped sweep is stopped by ``X_c`` (the fast states of the base reach the far end
    of the corridor before its slow ones): the clipped set's vertices are checked by one block LP each try.
    """
    from ..geometry import vertices

    def ok(delta):
        P = intersection(sweep_polytope(N, V, d, delta), Xc)
        try:
            Vc = vertices(P, tol)
        except (EmptySetError, GeometryError):
            return False
        return _reach_residual(Vc, target, A, B, u_box, W) <= -tol.atol

    ext = float(np.max(Xc.b) + np.max(np.abs(V)))          # far enough to leave X_c
    lo, hi = delta0, delta0 + 1.0
    while ok(hi) and hi < ext:
        lo, hi = hi, hi + 1.0
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo


def _volume(V: np.ndarray) -> float:
    if V.shape[1] > VOLUME_MAX_DIM or len(V) > VOLUME_MAX_VERTICES:
        return float("nan")
    try:
        return float(ConvexHull(V).volume)
    except (QhullError, ValueError):
        return float("nan")


def controllable_family(T0: Polytope, A, B, U: Zonotope, W: Zonotope, Xc: Polytope, entrance, *,
                        max_sets: int = 60, max_facets: int | None = None, exit=None,
                        volume_ratio: bool = True, tol: Tolerance | None = None, progress=None) -> Family:
    """Grow ``T_1, T_2, …`` from ``T_0`` until the entrance point is covered.

    Stops when ``entrance`` lies in ``T_j`` (``covered``), when ``T_j = T_{j−1}``
    (``saturated``), or after ``max_sets`` sets (``max_sets``); ``T_0`` is
    ``sets[0]``.

    Parameters
    ----------
    T0 : Polytope
        The terminal set (RPI), dimension n.
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    U : Zonotope
        The input box.
    W : Zonotope
        ``B_d D``.
    Xc : Polytope
        State constraints of the corridor.
    entrance : array_like, shape (n,)
    max_facets : int, optional
        Facet budget of every set (the bounded recursion, docs/method.md §1); None: exact.
    exit : array_like, shape (n,), optional
        With ``entrance``, the sweep direction ``d = entrance − exit`` of the bounded
        recursion (default: from the Chebyshev centre of ``T0``).
    volume_ratio : bool
        Compute ``vol(T_j)/vol(exact)`` for swept sets (one exact step each, n <= 4 only).
    progress : callable(j, T_j), optional
        Called after every set.

    Raises
    ------
    GeometryError
        ``T0`` (or its sum with the sweep segment) has more facets than ``max_facets``.
    """
    tol = get_tolerance(tol)
    A, B = np.asarray(A, float), np.asarray(B, float)
    entrance = np.asarray(entrance, float)
    sets, paths, ratios, modes = [T0], ["given"], [float("nan")], ["given"]
    reason = "max_sets"
    if T0.contains(entrance, tol):
        reason = "covered"
    bounded = max_facets is not None
    if bounded:
        from ..geometry import chebyshev_center, vertices
        if exit is None:
            exit = chebyshev_center(T0)[0]
        d = entrance - np.asarray(exit, float)
        if not np.linalg.norm(d) > tol.ztol:
            d = np.zeros_like(entrance)
        else:
            d = d / np.linalg.norm(d)
        V_last = vertices(T0, tol)
        need = max(T0.n_facets, len(sweep_normals(V_last, d, tol)) + Xc.n_facets if np.any(d) else 0)
        if need > max_facets:
            raise FacetBudgetError(f"max_facets={max_facets} is below the {need} facets the terminal set needs "
                                f"(T_0 and its sweep along the corridor)")
        u_box = np.abs(np.diag(U.generators))
    sweep = None          # (base vertices, normals, δ) once the bounded recursion has switched
    while reason == "max_sets" and len(sets) <= max_sets:
        log = []
        prev = sets[-1]
        try:
            if sweep is None:
                Tj, Vj = one_step_set(prev, A, B, U, W, Xc, tol, log, return_vertices=True)
            else:
                Tj = Vj = None
        except EmptySetError:
            break
        mode, ratio = "exact", 1.0
        if bounded and sweep is None:
            fits = Tj.n_facets <= max_facets and (not np.any(d) or
                                                  len(sweep_normals(Vj, d, tol)) + Xc.n_facets <= max_facets)
            if not fits:
                if not np.any(d):
                    raise GeometryError("bounded recursion needs an entrance distinct from the exit")
                sweep = (V_last, sweep_normals(V_last, d, tol), 0.0, False)
            else:
                V_last = Vj
        if sweep is not None:
            Vb, N, delta, clipped = sweep
            if not clipped:
                new = max_sweep(Vb, d, prev, delta, A, B, u_box, W, Xc, tol)
                clipped = new <= delta + tol.merge          # stopped: from now on clip by X_c
                delta = new
            if clipped:
                delta = max_clipped_sweep(Vb, N, d, prev, delta, A, B, u_box, W, Xc, tol)
            sweep = (Vb, N, delta, clipped)
            S = sweep_polytope(N, Vb, d, delta)
            Tj = minimal(intersection(S, Xc) if clipped else S, tol, log, verify=False)
            mode = "swept"
            ratio = float("nan")
            if volume_ratio and A.shape[0] <= VOLUME_MAX_DIM:
                try:
                    _, Ve = one_step_set(prev, A, B, U, W, Xc, tol, None, return_vertices=True)
                    from ..geometry import vertices as _verts
                    ratio = _volume(_verts(Tj, tol)) / _volume(Ve)
                except (EmptySetError, GeometryError):
                    pass
        paths.append(",".join(sorted({r.path for r in log if hasattr(r, "path")})))
        sets.append(Tj)
        ratios.append(ratio)
        modes.append(mode)
        if progress is not None:
            progress(len(sets) - 1, Tj)
        if Tj.contains(entrance, tol) and depth(Tj, entrance) > tol.atol:
            reason = "covered"
        elif contains_polytope(prev, Tj, tol.with_(atol=tol.merge)):
            reason = "saturated"
    return Family(sets, reason, paths, depth(sets[-1], entrance), ratios, modes, max_facets)
