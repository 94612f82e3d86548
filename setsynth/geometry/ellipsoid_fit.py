"""Maximum-volume ellipsoid inscribed in a polytope.

``max log det L  s.t.  ‖L a_i‖₂ + a_i·c <= b_i`` (Boyd & Vandenberghe, *Convex
Optimization*, §8.4.2), with ``E = {c + L u : ‖u‖ <= 1}`` and shape ``P = L²``
(L symmetric positive definite). Solved by cvxpy with Clarabel; SCS is the
fallback. The cvxpy problem is built once per (dimension, padded row count)
and re-solved with new parameter values (DPP), so the modelling layer is not
rebuilt for every set.
"""
from __future__ import annotations

import functools

import numpy as np

from ..errors import EmptySetError, NumericalError
from ..sets import Ellipsoid, Polytope
from ..tolerance import Tolerance, get_tolerance

SOLVERS = ("CLARABEL", "SCS")


@functools.lru_cache(maxsize=32)
def _problem(n: int, m: int):
    import cvxpy as cp
    L = cp.Variable((n, n), PSD=True)
    c = cp.Variable(n)
    A = cp.Parameter((m, n))
    b = cp.Parameter(m)
    cons = [cp.norm(A @ L, 2, axis=1) + A @ c <= b]
    return cp.Problem(cp.Maximize(cp.log_det(L)), cons), L, c, A, b


def inscribed_ellipsoid(P: Polytope, tol: Tolerance | None = None, log=None) -> Ellipsoid:
    """The maximum-volume ellipsoid inside a bounded, full-dimensional P.

    The solver's answer is shrunk about its centre just enough that
    ``h_E(a_i) <= b_i`` holds exactly in floating point for every row, so the
    result always lies inside P (its touching gap is reported by
    :func:`setsynth.geometry.operations.contains_ellipsoid`).

    Parameters
    ----------
    P : Polytope
    log : list, optional
        Receives ``("mvie", solver)`` tuples naming the solver used.

    Raises
    ------
    EmptySetError
        P is not full-dimensional.
    NumericalError
        Every solver failed.
    """
    import cvxpy as cp

    tol = get_tolerance(tol)
    n, m = P.dim, P.n_facets
    mp = int(16 * np.ceil(m / 16))
    # scale to a unit-size problem for the conic solvers
    from .lp import chebyshev_center
    x0, r = chebyshev_center(P)
    if not r > tol.atol:
        raise EmptySetError("inscribed ellipsoid of a polytope that is empty or flat")
    bs = P.b - P.A @ x0
    s = float(np.max(np.abs(bs)))
    Ap = np.zeros((mp, n))
    bp = np.ones(mp)
    Ap[:m], bp[:m] = P.A, bs / s
    prob, Lv, cv, Apar, bpar = _problem(n, mp)
    Apar.value, bpar.value = Ap, bp
    errors = []
    for solver in SOLVERS:
        try:
            prob.solve(solver=solver)
        except (cp.error.SolverError, ValueError, ArithmeticError) as exc:
            errors.append(f"{solver}: {exc}")
            continue
        if prob.status in ("optimal", "optimal_inaccurate") and Lv.value is not None:
            L = 0.5 * (Lv.value + Lv.value.T) * s
            c = cv.value * s + x0
            # make it strictly inside: shrink L by the worst ratio
            w, U = np.linalg.eigh(L)
            if w.min() <= 0:
                errors.append(f"{solver}: singular shape")
                continue
            slack = P.b - P.A @ c
            if np.any(slack <= 0):
                errors.append(f"{solver}: centre outside")
                continue
            reach = np.linalg.norm(P.A @ L, axis=1)
            ratio = float(np.min(slack / reach))
            if ratio < 1.0:
                L = L * ratio * (1.0 - 1e-12)
            if log is not None:
                log.append(("mvie", solver))
            return Ellipsoid(c, L @ L)
        errors.append(f"{solver}: status {prob.status}")
    raise NumericalError(f"inscribed ellipsoid failed: {errors}")
