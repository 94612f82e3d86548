"""Stabilising state-feedback gains."""
from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_are

from ..errors import GeometryError


def lqr_gain(A, B, Q, R) -> np.ndarray:
    """Discrete-time LQR gain ``F`` (shape (m, n)) for the law ``u = F x`` (note the sign: F = −K).

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    Q : ndarray, shape (n, n), symmetric positive semidefinite
    R : ndarray, shape (m, m), symmetric positive definite

    Raises
    ------
    GeometryError
        The Riccati equation has no stabilising solution, or A + B F is not Schur.
    """
    A, B, Q, R = (np.asarray(M, dtype=float) for M in (A, B, Q, R))
    try:
        P = solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise GeometryError(f"LQR: no stabilising Riccati solution ({exc})") from None
    F = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    rho = max(abs(np.linalg.eigvals(A + B @ F)))
    if not rho < 1.0:
        raise GeometryError(f"LQR gain is not stabilising (spectral radius {rho:.6g})")
    return F
