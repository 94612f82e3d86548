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


def contractive_set(AK, lam: float, tol: Tolerance | None = None) -> Polytope:
    """A λ-contractive polytope Ω for A_K (``A_K Ω ⊆ λ Ω``): the maximal invariant set of
    ``A_K / λ`` in the unit box (finite determination needs ``λ > ρ(A_K)``)."""
    n = AK.shape[0]
    O, _ = max_rpi(np.asarray(AK) / lam, Polytope.symmetric_box(np.ones(n)), Zonotope(np.zeros(n), np.zeros((n, 0))),
                   tol=tol)
    return O


def min_rpi(AK, W: Zonotope, *, epsilon: float = 5e-2, max_terms: int = 400,
            tol: Tolerance | None = None, log=None) -> tuple[Polytope, dict]:
    """Outer ε-approximation of the minimal RPI set ``F_∞ = ⊕_{i>=0} A_Kⁱ W``.

    In the spirit of Raković et al. (2005), with a λ-contractive polytope Ω
    in place of W so that a flat W (``B_d D`` with fewer disturbances than
    states, as here) is allowed:

    ``P = F_s ⊕ ε Ω``  with the smallest s such that ``A_K^s W ⊆ ε (1 − λ) Ω``.

    P is RPI: ``A_K P ⊕ W = F_s ⊕ A_K^s W ⊕ ε A_K Ω ⊆ F_s ⊕ ε(1 − λ)Ω ⊕ ελΩ = P``,
    and ``F_∞ ⊆ P ⊆ F_∞ ⊕ εΩ``.

    Returns
    -------
    P : Polytope
        Minimal H-representation (centred at the origin).
    info : dict
        ``{"s": s, "lambda": λ, "epsilon": ε}``.
    """
    from ..geometry import minkowski_sum
    tol = get_tolerance(tol)
    AK = np.asarray(AK, dtype=float)
    n = AK.shape[0]
    if not epsilon > 0:
        raise GeometryError(f"min_rpi epsilon must be > 0, got {epsilon}")
    rho = float(max(abs(np.linalg.eigvals(AK))))
    if not rho < 1:
        raise GeometryError(f"min_rpi needs a Schur-stable A_K (spectral radius {rho:.4g})")
    lam = 0.5 * (1.0 + rho)
    Omega = contractive_set(AK, lam, tol)
    M = np.eye(n)
    for s in range(0, max_terms + 1):
        AsW = W.linear_image(M)
        if np.all(AsW.support(Omega.A) <= epsilon * (1.0 - lam) * Omega.b):
            P = Polytope(Omega.A, epsilon * Omega.b)
            gens = [W.linear_image(np.linalg.matrix_power(AK, i)).generators for i in range(s)]
            G = np.hstack(gens) if gens else np.zeros((n, 0))
            for g in G.T:
                if np.linalg.norm(g) > tol.ztol:
                    P = minkowski_sum(P, Zonotope(np.zeros(n), g[:, None]), tol, log)
            return minimal(P, tol, log), {"s": s, "lambda": lam, "epsilon": epsilon}
        M = M @ AK
    raise GeometryError(f"minimal RPI approximation: no s <= {max_terms} reaches epsilon={epsilon}")
