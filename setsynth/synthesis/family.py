"""Robust one-step controllable families (METHOD §1.4, the paper's (25)-(26)).

``T_j = {x ∈ X_c : ∃u ∈ U, A x + B u ∈ T_{j−1} ⊖ B_d D}``. For invertible A,
``T_j = A⁻¹((T_{j−1} ⊖ B_d D) ⊕ (−B U)) ∩ X_c`` (exact, H-form throughout except
one vertex pass for the Minkowski sum); otherwise the lifted set in (x, u) is
projected onto x through its vertices.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import EmptySetError, FacetBoundError
from ..geometry import contains_polytope, depth, intersection, minimal, minkowski_sum, pontryagin_diff, preimage
from ..geometry.conversion import hull
from ..sets import Polytope, Zonotope
from ..tolerance import Tolerance, get_tolerance

STOP_REASONS = ("covered", "saturated", "max_sets")


@dataclass
class Family:
    """A nested family ``T_0 ⊆ T_1 ⊆ … ⊆ T_N`` with its stop reason and conversion paths."""

    sets: list[Polytope]
    stop_reason: str
    paths: list[str] = field(default_factory=list)   # conversion path per set
    entrance_depth: float = float("nan")             # min_i (b_i − a_i·x_in) in T_N
    volumes: list = field(default_factory=list)      # vol(T_j) when known from the construction
    volume_ratio: list = field(default_factory=list) # vol(T_j) / vol(exact one-step set), NaN: not computed

    def __len__(self) -> int:
        return len(self.sets)

    def index_of(self, x) -> int:
        """``min {j : x ∈ T_j}``, or −1 outside every set."""
        for j, T in enumerate(self.sets):
            if T.contains(x):
                return j
        return -1


def one_step_set(T: Polytope, A, B, U: Polytope | Zonotope, W: Zonotope, Xc: Polytope,
                 tol: Tolerance | None = None, log=None) -> Polytope:
    """``{x ∈ X_c : ∃u ∈ U, A x + B u ∈ T ⊖ W}`` as a minimal H-polytope."""
    tol = get_tolerance(tol)
    A, B = np.asarray(A, float), np.asarray(B, float)
    Tt = pontryagin_diff(T, W)
    n, m = B.shape
    if np.linalg.cond(A) < 1e10:
        minusBU = (U.linear_image(-B) if isinstance(U, Zonotope)
                   else Zonotope(np.zeros(n), np.zeros((n, 0))))
        if not isinstance(U, Zonotope):
            raise TypeError("one_step_set with invertible A expects U as a Zonotope (box)")
        S = minkowski_sum(minimal(Tt, tol, log, verify=False), minusBU, tol, log)
        return minimal(intersection(preimage(S, A), Xc), tol, log, verify=False)
    # lifted form: {(x, u) : A x + B u ∈ Tt, u ∈ U, x ∈ Xc}, projected onto x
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
    return P


def _box_rows(Z: Zonotope):
    G = Z.generators
    if G.shape[0] != G.shape[1] or np.count_nonzero(G - np.diag(np.diag(G))):
        raise TypeError("input set must be a box")
    h = np.abs(np.diag(G))
    e = np.eye(len(h))
    return np.vstack([e, -e]), np.concatenate([h + Z.center, h - Z.center])


def controllable_family(T0: Polytope, A, B, U: Zonotope, W: Zonotope, Xc: Polytope, entrance, *,
                        max_sets: int = 60, max_facets: int | str | None = None, tol: Tolerance | None = None,
                        progress=None) -> Family:
    """Grow ``T_1, T_2, …`` from ``T_0`` until the entrance point is covered.

    Stops when ``entrance`` lies in ``T_j`` (``covered``), when ``T_j = T_{j−1}``
    (``saturated``), or after ``max_sets`` sets (``max_sets``); ``T_0`` is
    ``sets[0]``.

    Parameters
    ----------
    max_facets : int or "default", optional
        The exact recursion has no bounded form: a set with more facets raises
        :class:`~setsynth.errors.FacetBoundError` (the frame construction,
        :mod:`setsynth.synthesis.frame`, bounds them). ``"default"``: 64, or the facets of
        ``T_0`` when it has more. None: no limit.
    progress : callable(j, T_j), optional
        Called after every set.
    """
    tol = get_tolerance(tol)
    limit = max(64, T0.n_facets) if max_facets == "default" else max_facets
    assert limit is None or isinstance(limit, int)
    entrance = np.asarray(entrance, float)
    sets, paths = [T0], ["given"]
    reason = "max_sets"
    if T0.contains(entrance, tol):
        reason = "covered"
    while reason == "max_sets" and len(sets) <= max_sets:
        log = []
        try:
            Tj = one_step_set(sets[-1], A, B, U, W, Xc, tol, log)
        except EmptySetError:
            break
        if limit is not None and Tj.n_facets > limit:
            raise FacetBoundError(f"T_{len(sets)} of the exact recursion has {Tj.n_facets} facets > max_facets = "
                                  f"{limit} (the exact recursion has no bounded form; synthesis: frame "
                                  f"bounds the facets for models of per-axis form); raise corridors[].max_facets")
        paths.append(",".join(sorted({r.path for r in log if hasattr(r, "path")})))
        prev = sets[-1]
        sets.append(Tj)
        if progress is not None:
            progress(len(sets) - 1, Tj)
        if Tj.contains(entrance, tol) and depth(Tj, entrance) > tol.atol:
            reason = "covered"
        elif contains_polytope(prev, Tj, tol.with_(atol=tol.merge)):
            reason = "saturated"
    return Family(sets, reason, paths, depth(sets[-1], entrance))
