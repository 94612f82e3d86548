"""Robust positively invariant (RPI) terminal sets for ``z⁺ = A_K z + w``, ``w ∈ W``.

* :func:`max_rpi` — the maximal RPI set inside a constraint polytope, by the
  Kolmanovsky–Gilbert recursion with finite determination (Kolmanovsky &
  Gilbert, 1998; Gilbert & Tan, 1991):
  ``O = {z : H A_K^k z <= h − Σ_{i<k} h_W(A_Kⁱᵀ Hᵀ), k = 0 … k*}``,
  stopping at the first k* whose new rows are all redundant.
* :func:`min_rpi` — an outer ε-approximation of the minimal RPI set
  (Raković, Kerrigan, Kouramas & Mayne, 2005):
  ``F(α, s) = (1 − α)⁻¹ ⊕_{i<s} A_Kⁱ W`` with ``A_K^s W ⊆ α W``.

Both work in deviation coordinates z = x − x_eq; the caller translates.
"""
from __future__ import annotations

import itertools

import numpy as np

from ..errors import EmptySetError, GeometryError
from ..geometry import is_full_dimensional, minimal
from ..geometry.lp import _HighsLP
from ..sets import Polytope, Zonotope
from ..tolerance import Tolerance, get_tolerance


def max_rpi(AK, constraints: Polytope, W: Zonotope, *, max_iter: int = 200,
            tol: Tolerance | None = None, log=None) -> tuple[Polytope, int]:
    """Maximal RPI set of ``z⁺ = A_K z + w`` inside ``constraints``.

    Parameters
    ----------
    AK : ndarray, shape (n, n), Schur stable
    constraints : Polytope
        Constraints on z (state and ``F z ∈ U`` already stacked).
    W : Zonotope
        Disturbance set (in the state space, i.e. ``B_d D``).

    Returns
    -------
    O : Polytope
        Minimal H-representation.
    k_star : int
        Determination index.

    Raises
    ------
    EmptySetError
        The set is empty (the disturbance is too large for the constraints).
    GeometryError
        No finite determination within ``max_iter`` steps.
    """
    tol = get_tolerance(tol)
    AK = np.asarray(AK, dtype=float)
    H, h = constraints.A, constraints.b.copy()
    rows_A, rows_b = [H], [h]
    M = np.eye(AK.shape[0])        # A_K^k
    shrink = np.zeros_like(h)      # Σ_{i<k} h_W((H A_K^i)ᵀ)
    for k in range(1, max_iter + 1):
        shrink = shrink + W.support(H @ M)
        M = M @ AK
        newA, newb = H @ M, h - shrink
        if np.any(newb < -tol.atol) and np.any(np.linalg.norm(newA, axis=1) < tol.ztol):
            raise EmptySetError("maximal RPI set is empty: the disturbance exceeds the constraints")
        cur = Polytope(np.vstack(rows_A), np.concatenate(rows_b))
        if not is_full_dimensional(cur, tol):
            raise EmptySetError("maximal RPI set is empty or flat: the disturbance is too large for the constraints")
        lp = _HighsLP(cur.A, cur.b)
        redundant = True
        for a, bb in zip(newA, newb):
            st, val, _ = lp.maximize(a)
            if st != "optimal" or val > bb + tol.slack(bb):
                redundant = False
                break
        if redundant:
            return minimal(cur, tol, log), k - 1
        rows_A.append(newA)
        rows_b.append(newb)
    raise GeometryError(f"maximal RPI set: no finite determination within {max_iter} steps")


def zonotope_halfspaces(Z: Zonotope, tol: Tolerance | None = None) -> Polytope:
    """Exact H-representation of a full-dimensional zonotope.

    Facet normals are orthogonal to (n − 1)-subsets of generators; offsets are
    the support function. Generators that are zero or parallel are merged first.
    """
    tol = get_tolerance(tol)
    G = Z.generators
    n = Z.dim
    norms = np.linalg.norm(G, axis=0)
    G = G[:, norms > tol.ztol * max(1.0, norms.max(initial=0.0))]
    # merge parallel generators (sum of absolute contributions along the common direction)
    units, merged = [], []
    for g in G.T:
        u = g / np.linalg.norm(g)
        for k, v in enumerate(units):
            if abs(abs(u @ v) - 1.0) < tol.merge:
                merged[k] += abs(g @ v)
                break
        else:
            units.append(u)
            merged.append(np.linalg.norm(g))
    G = np.array([u * s for u, s in zip(units, merged)]).T
    if G.shape[1] < n or np.linalg.matrix_rank(G) < n:
        raise EmptySetError("zonotope is not full-dimensional")
    idx = np.array(list(itertools.combinations(range(G.shape[1]), n - 1)))
    S = np.transpose(G[:, idx], (1, 2, 0))          # (k, n-1, n): rows are generators
    _, sv, vt = np.linalg.svd(S)                    # batched; null vector = last row of vt
    ok = sv[:, -1] > tol.merge * sv[:, 0]
    V = vt[ok, -1, :]
    N = np.vstack([V, -V])
    return Polytope(N, Z.support(N))


def min_rpi(AK, W: Zonotope, *, epsilon: float = 1e-2, max_terms: int = 200,
            tol: Tolerance | None = None, log=None) -> tuple[Polytope, dict]:
    """Outer ε-approximation of the minimal RPI set (Raković et al., 2005).

    Picks the smallest s with ``A_K^s W ⊆ α W`` for an α such that
    ``α (1 − α)⁻¹ F_s ⊆ B_∞(ε)`` (Theorem 2 / Algorithm 1 of the paper, in the
    ∞-norm), and returns ``(1 − α)⁻¹ F_s`` with ``F_s = ⊕_{i<s} A_Kⁱ W``.

    Returns
    -------
    P : Polytope
        Minimal H-representation (centred at the origin).
    info : dict
        ``{"s": s, "alpha": α}``.
    """
    tol = get_tolerance(tol)
    AK = np.asarray(AK, dtype=float)
    n = AK.shape[0]
    if not epsilon > 0:
        raise GeometryError(f"min_rpi epsilon must be > 0, got {epsilon}")
    Wh = zonotope_halfspaces(W, tol)
    gens = [W.generators]
    M = np.eye(n)
    E = np.vstack([np.eye(n), -np.eye(n)])
    for s in range(1, max_terms + 1):
        M = M @ AK
        Fs = Zonotope(np.zeros(n), np.hstack(gens))
        AsW = W.linear_image(M)
        # α(s) = max_i h_W(A^sᵀ f_i) / g_i  over the facets (f_i, g_i) of W
        alpha = float(np.max(AsW.support(Wh.A) / Wh.b))
        # M(s) = max_j h_{F_s}(±e_j): the ∞-norm size of F_s
        size = float(np.max(Fs.support(E)))
        if alpha < 1.0 and alpha / (1.0 - alpha) * size <= epsilon:
            Z = Zonotope(np.zeros(n), Fs.generators / (1.0 - alpha))
            return minimal(zonotope_halfspaces(Z, tol), tol, log), {"s": s, "alpha": alpha}
        gens.append(AsW.generators)
    raise GeometryError(f"minimal RPI approximation: no s <= {max_terms} reaches epsilon={epsilon}")
